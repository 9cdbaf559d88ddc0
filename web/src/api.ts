// The shell server's HTTP API. Every URL is relative to the page, so each request carries the
// session cookie the server set when the page was opened with its token; the token itself is
// never stored by the page.

import type { Envelope, Shown } from "./messages";
import { SHOWN_KINDS, isShown } from "./messages";

/** A request the server refused or could not answer; `message` is the server's own error. */
export class ApiError extends Error {
  readonly status: number;

  constructor(message: string, status: number) {
    super(message);
    this.name = "ApiError";
    this.status = status;
  }
}

/** A run folder as the run list gives it; a field its summary lacks is null. */
export interface RunInfo {
  id: string;
  name: string | null;
  environment: string | null;
  frames: number | null;
  created_utc: string | null;
  start_utc: string | null;
  duration_s: number | null;
  distance_m: number | null;
  has_record: boolean;
  products_level: string | null;
  /** Why the summary could not be read, or null. */
  problem?: string | null;
}

type Stats = { mean: number; min: number; max: number; std: number } | null;

/** The parts of summary.json (schema ilp.run-summary, docs/run-folder.md) the page shows. */
export interface RunSummary {
  frames: number;
  seed: number;
  start_utc: string;
  duration_s: number;
  scenario: { name: string; environment: string };
  camera?: { width: number; height: number };
  truth?: { distance_m: number; height_agl_m: Stats };
  estimate?: {
    available: boolean;
    frames_lost?: number;
    horizontal_error_m?: { max: number | null; final: number | null };
    drift_pct_of_distance_final?: number | null;
    fused?: {
      available: boolean;
      fixes_attempted?: number;
      fixes_accepted?: number;
      horizontal_error_m?: { max: number | null; final: number | null };
    };
  };
  coverage?: { area_km2: number };
  downlink?: { passes: number; goodput_bytes: number; frames: number; frames_returned: number };
}

/** trajectory.csv as the server gives it: the header and the rows (empty cells null). */
export interface TrajectoryTable {
  columns: string[];
  rows: (number | string | null)[][];
}

export interface Footprint {
  frame: number;
  /** The footprint's outline, flight-plane metres (x east, y north). */
  polygon_xy_m: [number, number][];
  /** Forward overlap with the previous frame, null for the first. */
  forward_overlap: number | null;
}

export async function getJson<T>(path: string): Promise<T> {
  let response: Response;
  try {
    response = await fetch(path, { headers: { Accept: "application/json" } });
  } catch (err) {
    throw new ApiError(`${path}: the shell server cannot be reached (${String(err)})`, 0);
  }
  if (!response.ok) {
    throw new ApiError(`${path}: ${await errorText(response)}`, response.status);
  }
  try {
    return (await response.json()) as T;
  } catch {
    throw new ApiError(`${path}: the server's answer is not JSON`, response.status);
  }
}

/** The server's JSON error of a refused request and its status, or the status alone. */
export async function errorText(response: Response): Promise<string> {
  const status = `${response.status} ${response.statusText}`.trim();
  try {
    const body: unknown = await response.json();
    if (body && typeof body === "object" && "error" in body && typeof body.error === "string") {
      return `${body.error} (${status})`;
    }
  } catch {
    // Not JSON: the status says it all.
  }
  return status;
}

/** POST a JSON body; the answer's JSON, or an ApiError with the server's message. */
export async function postJson<T>(path: string, body: unknown): Promise<T> {
  let response: Response;
  try {
    response = await fetch(path, {
      method: "POST",
      headers: { Accept: "application/json", "Content-Type": "application/json" },
      body: JSON.stringify(body),
    });
  } catch (err) {
    throw new ApiError(`${path}: the shell server cannot be reached (${String(err)})`, 0);
  }
  if (!response.ok) {
    throw new ApiError(`${path}: ${await errorText(response)}`, response.status);
  }
  try {
    return (await response.json()) as T;
  } catch {
    throw new ApiError(`${path}: the server's answer is not JSON`, response.status);
  }
}

function runPath(id: string): string {
  return `/api/runs/${encodeURIComponent(id)}`;
}

export async function listRuns(): Promise<RunInfo[]> {
  return (await getJson<{ runs: RunInfo[] }>("/api/runs")).runs;
}

export function getSummary(id: string): Promise<RunSummary> {
  return getJson<RunSummary>(runPath(id));
}

export function getTrajectory(id: string): Promise<TrajectoryTable> {
  return getJson<TrajectoryTable>(`${runPath(id)}/trajectory`);
}

export async function getFootprints(id: string): Promise<Footprint[]> {
  return (await getJson<{ footprints: Footprint[] }>(`${runPath(id)}/footprints`)).footprints;
}

/** Every message of the kinds the page shows, page after page of the messages endpoint. */
export async function getMessages(id: string): Promise<Shown[]> {
  const messages: Shown[] = [];
  const kinds = SHOWN_KINDS.join(",");
  let fromS: number | null = 0;
  // Each page starts at the time the previous one gave; a message on its border may come
  // twice, and the state keeps one of each (kind, seq).
  for (let page = 0; fromS !== null && page < 10_000; page++) {
    const query = new URLSearchParams({ from_s: String(fromS), kinds, limit: "5000" });
    const body = await getJson<{ messages: Envelope[]; next_from_s: number | null }>(
      `${runPath(id)}/messages?${query}`,
    );
    for (const m of body.messages) if (isShown(m)) messages.push(m);
    if (body.next_from_s !== null && body.next_from_s <= fromS && body.messages.length === 0) break;
    fromS = body.next_from_s;
  }
  return messages;
}

export function thumbnailUrl(id: string, frame: number): string {
  return `${runPath(id)}/frames/${frame}/thumbnail`;
}

export function replayUrl(id: string, fromS: number, speed: number): string {
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  const query = new URLSearchParams({ from_s: String(fromS), speed: String(speed) });
  return `${scheme}//${location.host}${runPath(id)}/replay?${query}`;
}

// ---- a run's products (src/ilp/ground/shell/products.py) ----------------------------------

/** A map layer of a run (`GET /layers`): its raster's grid, and how its tiles are drawn. */
export interface LayerInfo {
  name: "dem" | "ortho" | "features";
  title: string;
  file: string;
  /** Changes when the file does: part of the tiles' URL. */
  version: string;
  /** [x_min, y_min, x_max, y_max], flight-plane metres. */
  bounds_m: [number, number, number, number];
  shape: [number, number];
  cell_m: number;
  zoom: [number, number];
  unit?: string;
  /** The legend's range: the DEM's heights, the ortho-mosaic's grey stretch. */
  range?: [number, number] | null;
  ramp?: [number, string][];
  classes?: { code: number; name: string; colour: string }[];
  block_cells?: number;
}

export interface LayerList {
  layers: LayerInfo[];
  missing: { name: string; reason: string }[];
}

/** A product the ground received (`GET /received`). */
export interface ReceivedProduct {
  key: string;
  product_id: string;
  kind: "image" | "pose" | "metadata" | "dem_tile" | "other";
  frame: number | null;
  layers_received: number;
  layers_total: number | null;
  /** Bytes of the codestream holding layers 1..k, for each whole layer held. */
  layer_bytes?: number[];
  total_bytes: number;
  received_bytes: number;
  verified_bytes: number;
  complete: boolean;
  first_s: number | null;
  complete_s: number | null;
  last_s: number | null;
}

export interface LatencyStats {
  count: number;
  median: number | null;
  p90: number | null;
  max: number | null;
}

export interface KindLatency {
  products: number | null;
  received: number;
  complete: number;
  never_received: number | null;
  never_complete: number | null;
  first_s: LatencyStats;
  complete_s: LatencyStats;
}

/** The evaluation figures the server computes (`GET /evaluation`). */
export interface ServerEvaluation {
  latency:
    | { available: true; source: string; frames: number; kinds: Record<string, KindLatency> }
    | { available: false; reason: string };
  richness_ranking: RichnessRanking;
}

/** A frame's on-board richness (science.json) and its truth science score. */
export interface RankingPair {
  frame: number;
  richness: number;
  truth: number;
}

/** The on-board richness ranked against the truth (truth/richness_ranking.json), or why it is
 * not there and whether the server can compute it (`POST /evaluation/ranking`). The
 * correlations are null for fewer than three frames or a constant series (`note`). */
export type RichnessRanking =
  | {
      available: true;
      spearman_rho: number | null;
      kendall_tau: number | null;
      frames: number;
      frames_rated: number | null;
      pairs: RankingPair[];
      note: string | null;
      created_utc: string | null;
      elapsed_s: number | null;
    }
  | { available: false; reason: string; computable: boolean };

export function getLayers(id: string): Promise<LayerList> {
  return getJson<LayerList>(`${runPath(id)}/layers`);
}

export function layerTileUrl(id: string, layer: LayerInfo): string {
  return `${runPath(id)}/layers/${layer.name}/{z}/{x}/{y}.png?v=${encodeURIComponent(layer.version)}`;
}

/** The products the ground holds, and why there are none when the run has no ground folder. */
export function getReceived(
  id: string,
): Promise<{ products: ReceivedProduct[]; reason: string | null }> {
  return getJson(`${runPath(id)}/received`);
}

export function previewUrl(id: string, key: string, layers: number): string {
  return `${runPath(id)}/received/${encodeURIComponent(key)}/preview.png?layers=${layers}`;
}

export function downloadUrl(id: string, key: string): string {
  return `${runPath(id)}/received/${encodeURIComponent(key)}/download`;
}

export function getEvaluation(id: string): Promise<ServerEvaluation> {
  return getJson<ServerEvaluation>(`${runPath(id)}/evaluation`);
}

/** Rank the run's richness against the truth (the server runs `ilp evaluate richness`: seconds
 * to a minute); the evaluation with it. */
export function computeRanking(id: string): Promise<ServerEvaluation> {
  return postJson<ServerEvaluation>(`${runPath(id)}/evaluation/ranking`, {});
}
