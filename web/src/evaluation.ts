// A run's evaluation: the figures of its summary.json (docs/run-folder.md) in one table with
// their units, and its horizontal errors (relative navigation and fused, from trajectory.csv)
// against the distance travelled. Several runs side by side use the same figures, a column
// per run, and one plot. A figure the summary lacks is "–" with a note saying why; nothing is
// computed that the run did not record, except the errors of trajectory.csv's own columns.

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";

import type {
  KindLatency,
  RichnessRanking,
  RunSummary,
  ServerEvaluation,
  TrajectoryTable,
} from "./api";
import { Trajectory } from "./flight";
import { COLOURS } from "./map";

/** A run as the evaluation reads it. */
export interface EvalRun {
  id: string;
  summary: RunSummary;
  trajectory: TrajectoryTable;
  /** The server's ranking against the truth (`GET /evaluation`), once known. */
  ranking?: RichnessRanking | null;
}

/** One figure of the table. */
interface FigureSpec {
  key: string;
  label: string;
  unit: string;
  /** Its place in summary.json, a dotted path. */
  path: string;
  digits: number;
  /** The figure is shown multiplied by this (bytes as kB, seconds as minutes, ...). */
  scale?: number;
  /** Why the figure is null, when summary.json says so by a null. */
  whyNull?: string;
}

interface GroupSpec {
  title: string;
  /** The summary's section the group reads, if one; its absence is each figure's note. */
  section?: string;
  /** Why the section is there but holds no figures (`available: false`). */
  unavailable?: (s: Record<string, unknown>) => string | null;
  figures: FigureSpec[];
}

/** What a figure shows for one run: its text and, for "–", why. */
export interface FigureValue {
  text: string;
  value: number | null;
  note: string | null;
}

const NO_FIX = "no fix accepted";

function availability(name: string, path: string) {
  return (s: Record<string, unknown>): string | null => {
    const section = lookup(s, path);
    if (section && typeof section === "object" && "available" in section) {
      if (section.available === false) {
        const reason = "reason" in section && typeof section.reason === "string";
        return `the run has no ${name}${reason ? `: ${String(section.reason)}` : ""}`;
      }
    }
    return null;
  };
}

const GROUPS: GroupSpec[] = [
  {
    title: "Run",
    figures: [
      { key: "run.frames", label: "frames", unit: "", path: "frames", digits: 0 },
      {
        key: "run.distance",
        label: "distance travelled (true, horizontal)",
        unit: "m",
        path: "truth.distance_m",
        digits: 0,
      },
      {
        key: "run.duration",
        label: "duration",
        unit: "min",
        path: "duration_s",
        digits: 1,
        scale: 1 / 60,
      },
      {
        key: "run.coverage",
        label: "area imaged (union of footprints)",
        unit: "km²",
        path: "coverage.area_km2",
        digits: 2,
      },
    ],
  },
  {
    title: "Relative navigation",
    section: "estimate",
    unavailable: availability("navigation estimate", "estimate"),
    figures: [
      {
        key: "nav.frames_localised",
        label: "frames localised",
        unit: "",
        path: "estimate.frames_localised",
        digits: 0,
      },
      {
        key: "nav.frames_lost",
        label: "frames lost",
        unit: "",
        path: "estimate.frames_lost",
        digits: 0,
      },
      {
        key: "nav.error_final",
        label: "horizontal error, last localised frame",
        unit: "m",
        path: "estimate.horizontal_error_m.final",
        digits: 2,
      },
      {
        key: "nav.error_max",
        label: "horizontal error, max",
        unit: "m",
        path: "estimate.horizontal_error_m.max",
        digits: 2,
      },
      {
        key: "nav.drift_final",
        label: "drift, last localised frame",
        unit: "% of distance",
        path: "estimate.drift_pct_of_distance_final",
        digits: 3,
      },
      {
        key: "nav.drift10_max",
        label: "drift after frame 10, max",
        unit: "% of distance",
        path: "estimate.drift_pct_of_distance_after_frame_10.max",
        digits: 3,
        whyNull: "no frame after the tenth",
      },
      {
        key: "nav.alt_final",
        label: "altitude error, last frame",
        unit: "m",
        path: "estimate.altitude_error_m.final",
        digits: 2,
      },
      {
        key: "nav.heading_final",
        label: "heading error, last frame",
        unit: "°",
        path: "estimate.heading_error_deg.final",
        digits: 2,
      },
    ],
  },
  {
    title: "Fused (relative navigation and absolute fixes)",
    section: "estimate",
    unavailable: availability("fused estimate", "estimate.fused"),
    figures: [
      {
        key: "fused.error_final",
        label: "horizontal error, last frame",
        unit: "m",
        path: "estimate.fused.horizontal_error_m.final",
        digits: 2,
      },
      {
        key: "fused.error_max",
        label: "horizontal error, max",
        unit: "m",
        path: "estimate.fused.horizontal_error_m.max",
        digits: 2,
      },
      {
        key: "fused.alt_final",
        label: "altitude error, last frame",
        unit: "m",
        path: "estimate.fused.altitude_error_m.final",
        digits: 2,
      },
      {
        key: "fix.attempted",
        label: "absolute fixes attempted",
        unit: "",
        path: "estimate.fused.fixes_attempted",
        digits: 0,
      },
      {
        key: "fix.accepted",
        label: "absolute fixes accepted",
        unit: "",
        path: "estimate.fused.fixes_accepted",
        digits: 0,
      },
      {
        key: "fix.error_mean",
        label: "accepted fixes' horizontal error, mean",
        unit: "m",
        path: "estimate.fused.fix_error_m.mean",
        digits: 2,
        whyNull: NO_FIX,
      },
      {
        key: "fix.error_max",
        label: "accepted fixes' horizontal error, max",
        unit: "m",
        path: "estimate.fused.fix_error_m.max",
        digits: 2,
        whyNull: NO_FIX,
      },
      {
        key: "fix.nees",
        label: "fixes' normalised error, horizontal (≈ 1: honest covariance)",
        unit: "",
        path: "estimate.fused.fix_normalised_error.horizontal",
        digits: 2,
        whyNull: NO_FIX,
      },
    ],
  },
  {
    title: "DEM against the truth",
    section: "dem",
    unavailable: availability("DEM", "dem"),
    figures: [
      { key: "dem.pairs", label: "stereo pairs fused", unit: "", path: "dem.pairs", digits: 0 },
      {
        key: "dem.pairs_skipped",
        label: "stereo pairs skipped",
        unit: "",
        path: "dem.pairs_skipped",
        digits: 0,
      },
      {
        key: "dem.rmse",
        label: "mosaic RMSE, absolute (navigation drift included)",
        unit: "m",
        path: "dem.mosaic.rmse_m",
        digits: 2,
      },
      {
        key: "dem.rmse_coregistered",
        label: "mosaic RMSE, co-registered",
        unit: "m",
        path: "dem.mosaic.rmse_coregistered_m",
        digits: 2,
      },
      { key: "dem.bias", label: "mosaic bias", unit: "m", path: "dem.mosaic.bias_m", digits: 2 },
      {
        key: "dem.p95",
        label: "mosaic |error|, 95th percentile",
        unit: "m",
        path: "dem.mosaic.p95_abs_m",
        digits: 2,
      },
      {
        key: "dem.area",
        label: "area of valid cells",
        unit: "km²",
        path: "dem.area_km2",
        digits: 2,
      },
      {
        key: "dem.footprint_measured",
        label: "footprint share measured, median",
        unit: "%",
        path: "dem.footprint_measured_fraction.median",
        digits: 1,
        scale: 100,
      },
    ],
  },
  {
    title: "Science (richness)",
    section: "science",
    figures: [
      {
        key: "sci.rated",
        label: "frames rated",
        unit: "",
        path: "science.frames_rated",
        digits: 0,
      },
      {
        key: "sci.richness_mean",
        label: "richness, mean",
        unit: "[0, 1]",
        path: "science.richness.mean",
        digits: 3,
      },
      {
        key: "sci.richness_min",
        label: "richness, min",
        unit: "[0, 1]",
        path: "science.richness.min",
        digits: 3,
      },
      {
        key: "sci.richness_max",
        label: "richness, max",
        unit: "[0, 1]",
        path: "science.richness.max",
        digits: 3,
      },
      {
        key: "sci.steps_overran",
        label: "cycles whose on-board time overran them",
        unit: "",
        path: "science.steps_overran",
        digits: 0,
      },
    ],
  },
  {
    title: "Downlink",
    section: "downlink",
    figures: [
      { key: "dl.passes", label: "relay passes", unit: "", path: "downlink.passes", digits: 0 },
      {
        key: "dl.passes_cut_short",
        label: "passes cut short",
        unit: "",
        path: "downlink.passes_cut_short",
        digits: 0,
      },
      {
        key: "dl.frames_returned",
        label: "frames returned (base layer on the ground)",
        unit: "",
        path: "downlink.frames_returned",
        digits: 0,
      },
      {
        key: "dl.products_complete",
        label: "products complete on the ground",
        unit: "",
        path: "downlink.products_complete",
        digits: 0,
      },
      {
        key: "dl.bytes_returned",
        label: "bytes returned (confirmed)",
        unit: "kB",
        path: "downlink.bytes_returned",
        digits: 1,
        scale: 1 / 1000,
      },
      {
        key: "dl.latency_median",
        label: "latency, acquisition to the ground, median",
        unit: "min",
        path: "downlink.latency_s.median",
        digits: 1,
        scale: 1 / 60,
        whyNull: "no frame returned",
      },
      {
        key: "dl.latency_p90",
        label: "latency, 90th percentile",
        unit: "min",
        path: "downlink.latency_s.p90",
        digits: 1,
        scale: 1 / 60,
        whyNull: "no frame returned",
      },
      {
        key: "dl.latency_max",
        label: "latency, max",
        unit: "min",
        path: "downlink.latency_s.max",
        digits: 1,
        scale: 1 / 60,
        whyNull: "no frame returned",
      },
    ],
  },
];

/** The row of the ranking of richness against the truth (after the science group). */
const RANK_KEY = "sci.rank_truth";
const RANK_LABEL = "richness ranked against the truth score (Spearman ρ)";
export const RANK_MISSING =
  "not in the run record: summary.json's science section holds no ranking of richness against a truth score";

/** The value at a dotted path: undefined where the summary has no such field, null where it or
 * a section on its way is null (`fix_error_m: null`: no statistics to take a mean from). */
function lookup(obj: unknown, path: string): unknown {
  let at: unknown = obj;
  for (const part of path.split(".")) {
    if (at === null) return null;
    if (typeof at !== "object" || !(part in at)) return undefined;
    at = (at as Record<string, unknown>)[part];
  }
  return at;
}

/** A number as the table shows it: fixed decimals, a true minus sign. */
export function formatFigure(v: number, digits: number): string {
  return v.toFixed(digits).replace(/^-/, "−");
}

function missing(note: string): FigureValue {
  return { text: "–", value: null, note };
}

function figureValue(s: RunSummary, group: GroupSpec, spec: FigureSpec): FigureValue {
  const root = s as unknown as Record<string, unknown>;
  if (group.section !== undefined && lookup(root, group.section) === undefined)
    return missing(`summary.json has no ${group.section} section`);
  const why = group.unavailable?.(root);
  if (why) return missing(why);
  const v = lookup(root, spec.path);
  if (v === undefined) return missing(`summary.json has no ${spec.path}`);
  if (v === null) return missing(spec.whyNull ?? `summary.json's ${spec.path} is null`);
  if (typeof v !== "number" || !Number.isFinite(v))
    return missing(`summary.json's ${spec.path} is not a number`);
  const shown = v * (spec.scale ?? 1);
  return { text: formatFigure(shown, spec.digits), value: shown, note: null };
}

/** The Spearman ρ of richness against the truth: the server's ranking
 * (truth/richness_ranking.json) when there is one, else the science section's if it holds one;
 * "–" with the server's reason or the summary's. */
function rankValue(run: EvalRun): FigureValue {
  const r = run.ranking;
  if (r?.available) {
    if (r.spearman_rho === null) return missing(r.note ?? "no correlation over these frames");
    return {
      text: formatFigure(r.spearman_rho, 3),
      value: r.spearman_rho,
      note: `truth/richness_ranking.json, over ${r.frames} frames`,
    };
  }
  const s = run.summary;
  const science = lookup(s, "science");
  if (science && typeof science === "object") {
    for (const [k, v] of Object.entries(science as Record<string, unknown>)) {
      if (/spearman/i.test(k) && typeof v === "number" && Number.isFinite(v))
        return { text: formatFigure(v, 3), value: v, note: `summary.json's science.${k}` };
    }
  }
  return missing(r ? r.reason : RANK_MISSING);
}

interface Row {
  key: string;
  group: string;
  label: string;
  unit: string;
  values: FigureValue[];
}

function rows(runs: EvalRun[]): Row[] {
  const summaries = runs.map((r) => r.summary);
  const out: Row[] = [];
  for (const group of GROUPS) {
    for (const spec of group.figures) {
      out.push({
        key: spec.key,
        group: group.title,
        label: spec.label,
        unit: spec.unit,
        values: summaries.map((s) => figureValue(s, group, spec)),
      });
    }
    if (group.section === "science") {
      out.push({
        key: RANK_KEY,
        group: group.title,
        label: RANK_LABEL,
        unit: "",
        values: runs.map(rankValue),
      });
    }
  }
  return out;
}

function cell(tag: "td" | "th", text: string, className?: string): HTMLTableCellElement {
  const el = document.createElement(tag);
  el.textContent = text;
  if (className) el.className = className;
  return el;
}

/** The figures of one run: figure, value, unit, and a note where the value is missing. */
export function evaluationTable(table: HTMLTableElement, run: EvalRun): void {
  const head = document.createElement("thead");
  const hr = document.createElement("tr");
  hr.append(cell("th", "figure"), cell("th", "value"), cell("th", "unit"), cell("th", "note"));
  head.append(hr);
  const body = document.createElement("tbody");
  let group = "";
  for (const row of rows([run])) {
    if (row.group !== group) {
      group = row.group;
      const gr = document.createElement("tr");
      gr.className = "group";
      const th = cell("th", group);
      th.colSpan = 4;
      gr.append(th);
      body.append(gr);
    }
    const v = row.values[0]!;
    const tr = document.createElement("tr");
    tr.dataset["key"] = row.key;
    const value = cell("td", v.text, "value");
    if (v.note) value.title = v.note;
    tr.append(
      cell("td", row.label, "label"),
      value,
      cell("td", row.unit, "unit"),
      cell("td", v.text === "–" ? (v.note ?? "") : "", "note"),
    );
    body.append(tr);
  }
  table.replaceChildren(head, body);
}

/** The figures of several runs, a column per run; a missing one's note is its title and listed
 * under the table. */
export function comparisonTable(table: HTMLTableElement, runs: EvalRun[], notes: HTMLElement) {
  const head = document.createElement("thead");
  const hr = document.createElement("tr");
  hr.append(cell("th", "figure"), cell("th", "unit"));
  for (const run of runs) {
    const th = cell("th", run.id, "run-col");
    th.dataset["run"] = run.id;
    hr.append(th);
  }
  head.append(hr);
  const body = document.createElement("tbody");
  const listed: string[] = [];
  let group = "";
  for (const row of rows(runs)) {
    if (row.group !== group) {
      group = row.group;
      const gr = document.createElement("tr");
      gr.className = "group";
      const th = cell("th", group);
      th.colSpan = 2 + runs.length;
      gr.append(th);
      body.append(gr);
    }
    const tr = document.createElement("tr");
    tr.dataset["key"] = row.key;
    tr.append(cell("td", row.label, "label"), cell("td", row.unit, "unit"));
    row.values.forEach((v, i) => {
      const td = cell("td", v.text, "value");
      td.dataset["run"] = runs[i]!.id;
      if (v.note && v.text === "–") {
        td.title = v.note;
        const line = `${row.label}: ${v.note}`;
        const at = listed.indexOf(line);
        const n = at >= 0 ? at + 1 : listed.push(line);
        const sup = document.createElement("sup");
        sup.textContent = String(n);
        td.append(sup);
      }
      tr.append(td);
    });
    body.append(tr);
  }
  table.replaceChildren(head, body);
  notes.replaceChildren(
    ...listed.map((line, i) => {
      const li = document.createElement("li");
      li.textContent = `${i + 1}. ${line}`;
      return li;
    }),
  );
}

/** A run's horizontal errors (m) against the true distance travelled (km), from
 * trajectory.csv: the relative navigation's (est_*) and the fused (fused_*); null where the
 * frame has no such estimate. */
export interface ErrorCurve {
  distanceKm: number[];
  relative: (number | null)[];
  fused: (number | null)[] | null;
}

export function errorCurve(table: TrajectoryTable): ErrorCurve {
  const t = new Trajectory(table);
  const tx = t.column("true_x_m");
  const ty = t.column("true_y_m");
  const distanceKm: number[] = [];
  let total = 0;
  for (let i = 0; i < t.length; i++) {
    if (i > 0) total += Math.hypot(tx[i]! - tx[i - 1]!, ty[i]! - ty[i - 1]!);
    distanceKm.push(total / 1000);
  }
  const error = (xName: string, yName: string): (number | null)[] => {
    const x = t.column(xName);
    const y = t.column(yName);
    return distanceKm.map((_, i) => {
      const e = Math.hypot(x[i]! - tx[i]!, y[i]! - ty[i]!);
      return Number.isFinite(e) ? e : null;
    });
  };
  return {
    distanceKm,
    relative: error("est_x_m", "est_y_m"),
    fused: t.has("fused_x_m") && t.has("fused_y_m") ? error("fused_x_m", "fused_y_m") : null,
  };
}

/** A colour per run of a comparison (the first is the single run's). */
const RUN_COLOURS = ["#1565c0", "#c62828", "#2e7d32", "#6a1b9a", "#ef6c00", "#00838f"];

const PLOT_HEIGHT_PX = 300;

/** The error plot: each run's relative (dashed) and fused (solid) horizontal error; a single
 * run's in the map's colours, a comparison's a colour per run. The relative curve is drawn
 * after the fused one, so it stays visible where the two coincide (no fix accepted). */
export class ErrorPlot {
  private chart: uPlot | null = null;
  private readonly container: HTMLElement;

  constructor(container: HTMLElement, testid: string) {
    this.container = container;
    container.dataset["testid"] = testid;
    new ResizeObserver(() =>
      requestAnimationFrame(() => {
        const width = Math.max(container.clientWidth, 240);
        if (this.chart && width !== this.chart.width)
          this.chart.setSize({ width, height: PLOT_HEIGHT_PX });
      }),
    ).observe(container);
  }

  show(runs: EvalRun[]): void {
    this.chart?.destroy();
    this.chart = null;
    const series: uPlot.Series[] = [{ label: "distance travelled (km)" }];
    const tables: uPlot.AlignedData[] = [];
    let points = 0;
    runs.forEach((run, i) => {
      const c = errorCurve(run.trajectory);
      const one = runs.length === 1;
      const colour = RUN_COLOURS[i % RUN_COLOURS.length]!;
      const prefix = one ? "" : `${run.id}: `;
      const ys: (number | null)[][] = [];
      if (c.fused) {
        const stroke = one ? COLOURS.fused : colour;
        ys.push(c.fused);
        series.push({
          label: `${prefix}fused`,
          stroke,
          width: 2.5,
          spanGaps: false,
          points: { show: true, size: 7, fill: stroke },
        });
      }
      const stroke = one ? COLOURS.relative : colour;
      ys.push(c.relative);
      series.push({
        label: `${prefix}relative navigation`,
        stroke,
        dash: [6, 4],
        width: 1.5,
        spanGaps: false,
        points: { show: true, size: 4, fill: stroke },
      });
      for (const y of ys) points += y.filter((v) => v !== null).length;
      tables.push([c.distanceKm, ...ys] as uPlot.AlignedData);
    });
    const data = tables.length === 1 ? tables[0]! : uPlot.join(tables);
    const opts: uPlot.Options = {
      width: Math.max(this.container.clientWidth, 240),
      height: PLOT_HEIGHT_PX,
      scales: { x: { time: false } },
      legend: { live: true },
      cursor: { drag: { x: false, y: false } },
      axes: [
        { label: "distance travelled, true track (km)", labelSize: 18, size: 36 },
        { label: "horizontal error (m)", labelSize: 18, size: 58 },
      ],
      series,
    };
    this.chart = new uPlot(opts, data, this.container);
    this.container.dataset["points"] = String(points);
    this.container.dataset["series"] = String(series.length - 1);
  }
}

// ---- the figures the server computes (GET /api/runs/{id}/evaluation) ----------------------

const LATENCY_KINDS: [string, string][] = [
  ["image", "frames (image)"],
  ["pose", "poses"],
  ["metadata", "metadata"],
  ["dem_tile", "DEM tiles"],
];

function minutes(s: number | null): string {
  return s === null ? "–" : formatFigure(s / 60, 1);
}

/** The downlink latency per product kind and the ranking of richness against the truth, as
 * the server computed them from the flight record and the run's truth/; a missing one says
 * why, and a ranking the server can compute has a button calling `onCompute`. */
export function serverTable(
  table: HTMLTableElement,
  ev: ServerEvaluation,
  onCompute?: (button: HTMLButtonElement) => void,
): void {
  const head = document.createElement("thead");
  const hr = document.createElement("tr");
  for (const h of ["products", "received / all", "complete", "first bytes", "complete receipt"])
    hr.append(cell("th", h));
  head.append(hr);
  const body = document.createElement("tbody");
  const group = (title: string): void => {
    const tr = document.createElement("tr");
    tr.className = "group";
    const th = cell("th", title);
    th.colSpan = 5;
    tr.append(th);
    body.append(tr);
  };
  const note = (key: string, text: string): void => {
    const tr = document.createElement("tr");
    tr.dataset["key"] = key;
    const td = cell("td", `–  ${text}`, "note");
    td.colSpan = 5;
    tr.append(td);
    body.append(tr);
  };
  group("Downlink latency from acquisition, minutes: median / 90th percentile / max");
  if (ev.latency.available) {
    for (const [kind, label] of LATENCY_KINDS) {
      const k = ev.latency.kinds[kind];
      if (!k) continue;
      const tr = document.createElement("tr");
      tr.dataset["key"] = `latency.${kind}`;
      const all = k.products === null ? "?" : String(k.products);
      const stats = (s: KindLatency["first_s"]): string =>
        s.count === 0 ? "–" : `${minutes(s.median)} / ${minutes(s.p90)} / ${minutes(s.max)}`;
      const received = cell("td", `${k.received} / ${all}`, "value");
      if (k.never_received === null)
        received.title = "the record names only the tiles the ground received";
      else received.title = `${k.never_received} never received`;
      tr.append(
        cell("td", label, "label"),
        received,
        cell("td", String(k.complete), "value"),
        cell("td", stats(k.first_s), "value"),
        cell("td", stats(k.complete_s), "value"),
      );
      body.append(tr);
    }
  } else {
    note("latency", ev.latency.reason);
  }
  group("Richness ranked against the truth score");
  const r = ev.richness_ranking;
  if (r.available) {
    const tr = document.createElement("tr");
    tr.dataset["key"] = "ranking";
    tr.dataset["testid"] = "eval-ranking";
    const figure = (v: number | null): string => (v === null ? "–" : formatFigure(v, 3));
    const of =
      r.frames_rated !== null && r.frames_rated !== r.frames ? ` of ${r.frames_rated}` : "";
    const td = cell(
      "td",
      `Spearman ρ ${figure(r.spearman_rho)}, Kendall τ ${figure(r.kendall_tau)} over ${r.frames}${of} frames`,
      "value",
    );
    td.colSpan = 5;
    td.title = r.note ?? `truth/richness_ranking.json, computed ${r.created_utc ?? "?"}`;
    tr.append(td);
    body.append(tr);
  } else {
    note("ranking", r.reason);
    if (r.computable && onCompute) {
      const tr = document.createElement("tr");
      tr.dataset["key"] = "ranking-compute";
      const td = document.createElement("td");
      td.colSpan = 5;
      const button = document.createElement("button");
      button.type = "button";
      button.textContent = "Rank against the truth";
      button.dataset["testid"] = "eval-ranking-compute";
      button.title = "The server runs `ilp evaluate richness` on the run: seconds to a minute";
      button.addEventListener("click", () => onCompute(button));
      td.append(button);
      tr.append(td);
      body.append(tr);
    }
  }
  table.replaceChildren(head, body);
}

// ---- the ranking's scatter plot -----------------------------------------------------------

const RANK_PLOT_HEIGHT_PX = 260;

/** The ranking's pairs as points: each frame's on-board richness against its truth score
 * (uPlot, no lines); hidden while there is no ranking. */
export class RankingPlot {
  private chart: uPlot | null = null;
  private readonly container: HTMLElement;

  constructor(container: HTMLElement) {
    this.container = container;
    container.dataset["testid"] = "eval-ranking-plot";
    new ResizeObserver(() =>
      requestAnimationFrame(() => {
        const width = Math.max(container.clientWidth, 240);
        if (this.chart && width !== this.chart.width)
          this.chart.setSize({ width, height: RANK_PLOT_HEIGHT_PX });
      }),
    ).observe(container);
  }

  show(ranking: RichnessRanking | null | undefined): void {
    this.chart?.destroy();
    this.chart = null;
    if (!ranking?.available || ranking.pairs.length === 0) {
      this.container.hidden = true;
      this.container.dataset["points"] = "0";
      return;
    }
    this.container.hidden = false;
    // uPlot's x must rise: the points sorted by richness (no line joins them).
    const pairs = [...ranking.pairs].sort((a, b) => a.richness - b.richness);
    const data: uPlot.AlignedData = [pairs.map((p) => p.richness), pairs.map((p) => p.truth)];
    const opts: uPlot.Options = {
      width: Math.max(this.container.clientWidth, 240),
      height: RANK_PLOT_HEIGHT_PX,
      scales: { x: { time: false } },
      legend: { live: true },
      cursor: { drag: { x: false, y: false } },
      axes: [
        { label: "on-board richness (science.json)", labelSize: 18, size: 36 },
        { label: "truth science score", labelSize: 18, size: 52 },
      ],
      series: [
        { label: "richness" },
        {
          label: "truth score",
          stroke: COLOURS.fused,
          paths: () => null,
          points: { show: true, size: 8, fill: COLOURS.fused },
        },
      ],
    };
    this.chart = new uPlot(opts, data, this.container);
    this.container.dataset["points"] = String(pairs.length);
  }
}
