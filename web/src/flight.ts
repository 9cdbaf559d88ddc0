// What the page knows of one run: its files (the run list's entry, the summary, trajectory.csv,
// footprints.json), the record's messages, and how far the view has got through them. The map
// and the plots draw what `Flight` holds up to `nowS`: everything for a finished run at rest,
// the messages so far during a replay.

import type { Footprint, RunInfo, RunSummary, TrajectoryTable } from "./api";
import type {
  AbsoluteFixAttempt,
  DemTileUpdated,
  Fault,
  FrameAcquired,
  PassEnded,
  PassStarted,
  PoseFused,
  PoseRelative,
  RichnessAssessed,
  Shown,
  StoreOccupancy,
  TimeBudget,
  Vec2,
} from "./messages";

/** A point of a track: flight time and position in the flight plane, metres. */
export interface TrackPoint {
  t_s: number;
  x_m: number;
  y_m: number;
}

/** An absolute-fix attempt as the map draws it. */
export interface Fix {
  t_s: number;
  frame: number;
  accepted: boolean;
  reason: string | null;
  /** Accepted only: the fixed position and its 2×2 covariance, m². */
  xy_m: Vec2 | null;
  covariance_xy_m2: [Vec2, Vec2] | null;
  /** The mosaic rectangle matched, when the record says. */
  bounds_m: [number, number, number, number] | null;
}

/** trajectory.csv's columns as numbers (NaN for an empty cell or text). */
export class Trajectory {
  readonly length: number;
  private readonly byName = new Map<string, number[]>();
  private readonly texts = new Map<string, string[]>();

  constructor(table: TrajectoryTable) {
    this.length = table.rows.length;
    table.columns.forEach((name, j) => {
      this.byName.set(
        name,
        table.rows.map((row) => toNumber(row[j])),
      );
      this.texts.set(
        name,
        table.rows.map((row) => (row[j] === null || row[j] === undefined ? "" : String(row[j]))),
      );
    });
  }

  has(name: string): boolean {
    return this.byName.has(name);
  }

  /** A text column (empty strings for empty cells, or without the column). */
  text(name: string): string[] {
    return this.texts.get(name) ?? new Array<string>(this.length).fill("");
  }

  /** A column as numbers; all NaN when the file has no such column. */
  column(name: string): number[] {
    return this.byName.get(name) ?? new Array<number>(this.length).fill(Number.NaN);
  }
}

function toNumber(cell: number | string | null | undefined): number {
  if (typeof cell === "number") return cell;
  if (typeof cell === "string" && cell.trim() !== "") return Number(cell);
  return Number.NaN;
}

function key(m: Shown): string {
  return `${m.kind}:${m.seq}`;
}

export class Flight {
  readonly run: RunInfo;
  readonly summary: RunSummary;
  readonly trajectory: Trajectory;
  readonly footprints: Footprint[];
  /** Every message the page has of the run, in time order. */
  private readonly history: Shown[];
  private readonly known = new Set<string>();
  /** The messages in the lists by kind below. */
  private readonly filed = new Set<string>();

  /** The view's flight time: what happened after it is not shown. */
  nowS = Number.POSITIVE_INFINITY;

  // The messages up to nowS, by kind.
  frames: FrameAcquired[] = [];
  relative: PoseRelative[] = [];
  fused: PoseFused[] = [];
  fixAttempts: AbsoluteFixAttempt[] = [];
  richness: RichnessAssessed[] = [];
  budgets: TimeBudget[] = [];
  store: StoreOccupancy[] = [];
  passStarts: PassStarted[] = [];
  passEnds: PassEnded[] = [];
  faults: Fault[] = [];
  demTiles: DemTileUpdated[] = [];

  constructor(
    run: RunInfo,
    summary: RunSummary,
    trajectory: TrajectoryTable,
    footprints: Footprint[],
    messages: Shown[],
  ) {
    this.run = run;
    this.summary = summary;
    this.trajectory = new Trajectory(trajectory);
    this.footprints = [...footprints].sort((a, b) => a.frame - b.frame);
    this.history = [];
    for (const m of messages) {
      if (!this.known.has(key(m))) {
        this.known.add(key(m));
        this.history.push(m);
      }
    }
    this.history.sort((a, b) => a.t_s - b.t_s);
    this.showUpTo(Number.POSITIVE_INFINITY);
  }

  /** Whether the run has a flight record to replay and take the tracks from. */
  get hasRecord(): boolean {
    return this.run.has_record && this.history.length > 0;
  }

  /** The flight time of the first frame and of the record's last message (or the last frame). */
  get spanS(): [number, number] {
    const t = this.trajectory.column("t_s");
    const first = t.length > 0 ? t[0]! : 0;
    const lastFrame = t.length > 0 ? t[t.length - 1]! : 0;
    const lastMessage = this.history.length > 0 ? this.history[this.history.length - 1]!.t_s : 0;
    return [Math.min(first, 0), Math.max(lastFrame, lastMessage, this.summary.duration_s ?? 0)];
  }

  /** The flight time of the first and the last frame. */
  get framesSpanS(): [number, number] {
    const t = this.trajectory.column("t_s");
    if (t.length === 0) return [0, 1];
    return [t[0]!, Math.max(t[t.length - 1]!, t[0]! + 1)];
  }

  /** Show the messages up to `tS` only (a replay starting or seeking there). */
  showUpTo(tS: number): void {
    this.nowS = tS;
    this.frames = [];
    this.relative = [];
    this.fused = [];
    this.fixAttempts = [];
    this.richness = [];
    this.budgets = [];
    this.store = [];
    this.passStarts = [];
    this.passEnds = [];
    this.faults = [];
    this.demTiles = [];
    this.filed.clear();
    for (const m of this.history) {
      if (m.t_s > tS) break;
      this.file(m);
    }
  }

  /** A message of a replay, in time order after `showUpTo`: shown, and the view's time moves
   * to it. */
  add(m: Shown): void {
    const k = key(m);
    if (!this.known.has(k)) {
      // Kept for a later seek back; a replay's message usually is in the history already.
      this.known.add(k);
      let i = this.history.length;
      while (i > 0 && this.history[i - 1]!.t_s > m.t_s) i--;
      this.history.splice(i, 0, m);
    }
    this.nowS = Number.isFinite(this.nowS) ? Math.max(this.nowS, m.t_s) : m.t_s;
    if (!this.filed.has(k)) this.file(m);
  }

  private file(m: Shown): void {
    switch (m.kind) {
      case "frame_acquired":
        this.frames.push(m);
        break;
      case "pose_relative":
        this.relative.push(m);
        break;
      case "pose_fused":
        this.fused.push(m);
        break;
      case "absolute_fix":
        this.fixAttempts.push(m);
        break;
      case "richness":
        this.richness.push(m);
        break;
      case "time_budget":
        this.budgets.push(m);
        break;
      case "store_occupancy":
        this.store.push(m);
        break;
      case "pass_start":
        this.passStarts.push(m);
        break;
      case "pass_end":
        this.passEnds.push(m);
        break;
      case "fault":
        this.faults.push(m);
        break;
      case "dem_tile_updated":
        this.demTiles.push(m);
        break;
    }
    this.filed.add(key(m));
  }

  /** The index of the trajectory's last row at or before nowS (-1: none yet). */
  lastRow(): number {
    const t = this.trajectory.column("t_s");
    let i = -1;
    while (i + 1 < t.length && t[i + 1]! <= this.nowS + 1e-6) i++;
    return i;
  }

  /** The latest frame acquired by nowS: from the record, or trajectory.csv without one. */
  latestFrame(): FrameAcquired | { frame: number; t_s: number } | null {
    if (this.hasRecord) return this.frames.length > 0 ? this.frames[this.frames.length - 1]! : null;
    const i = this.lastRow();
    if (i < 0) return null;
    return { frame: this.trajectory.column("frame")[i]!, t_s: this.trajectory.column("t_s")[i]! };
  }

  /** The true track up to nowS (trajectory.csv's true_x_m, true_y_m). */
  trueTrack(): TrackPoint[] {
    return this.rows("true_x_m", "true_y_m");
  }

  /** The relative navigator's track: the record's pose_relative, else trajectory's est_*. */
  relativeTrack(): TrackPoint[] {
    if (!this.hasRecord) return this.rows("est_x_m", "est_y_m");
    const out: TrackPoint[] = [];
    for (const m of this.relative) {
      if (m.pose)
        out.push({ t_s: m.t_s, x_m: m.pose.p_cam_in_world_m[0], y_m: m.pose.p_cam_in_world_m[1] });
    }
    return out;
  }

  /** The fused track: the record's pose_fused, else trajectory's fused_*. */
  fusedTrack(): TrackPoint[] {
    if (!this.hasRecord) return this.rows("fused_x_m", "fused_y_m");
    return this.fused.map((m) => ({
      t_s: m.t_s,
      x_m: m.pose.p_cam_in_world_m[0],
      y_m: m.pose.p_cam_in_world_m[1],
    }));
  }

  /** The footprints of the frames acquired by nowS. */
  visibleFootprints(): Footprint[] {
    const latest = this.latestFrame();
    if (latest === null) return [];
    return this.footprints.filter((f) => f.frame <= latest.frame);
  }

  /** The absolute-fix attempts by nowS: the record's, else trajectory.csv's fix_* columns. */
  fixes(): Fix[] {
    if (this.hasRecord) {
      return this.fixAttempts.map((m) => ({
        t_s: m.t_s,
        frame: m.frame,
        accepted: m.accepted,
        reason: m.reason,
        xy_m: m.xy_m,
        covariance_xy_m2: m.covariance_xy_m2,
        bounds_m: m.bounds_m,
      }));
    }
    // trajectory.csv: the fix tried on a row, for its fix_frame.
    const col = (name: string): number[] => this.trajectory.column(name);
    const [t, frame, found] = [col("t_s"), col("fix_frame"), col("fix_found")];
    const [x, y] = [col("fix_x_m"), col("fix_y_m")];
    const [xx, xy, yy] = [col("fix_cov_xx_m2"), col("fix_cov_xy_m2"), col("fix_cov_yy_m2")];
    const why = this.trajectory.text("fix_reason");
    const out: Fix[] = [];
    for (let i = 0; i <= this.lastRow(); i++) {
      if (Number.isNaN(frame[i]!)) continue;
      const at: Vec2 = [x[i]!, y[i]!];
      const accepted = found[i] === 1 && Number.isFinite(at[0]) && Number.isFinite(at[1]);
      const cov: [Vec2, Vec2] = [
        [xx[i]!, xy[i]!],
        [xy[i]!, yy[i]!],
      ];
      out.push({
        t_s: t[i]!,
        frame: frame[i]!,
        accepted,
        reason: accepted ? null : why[i] || "refused",
        xy_m: accepted ? at : null,
        covariance_xy_m2: accepted && cov.flat().every(Number.isFinite) ? cov : null,
        bounds_m: null,
      });
    }
    return out;
  }

  /** Horizontal distance along the true track to each row, metres. */
  distanceAlongM(): number[] {
    const x = this.trajectory.column("true_x_m");
    const y = this.trajectory.column("true_y_m");
    const d: number[] = [];
    let total = 0;
    for (let i = 0; i < x.length; i++) {
      if (i > 0) total += Math.hypot(x[i]! - x[i - 1]!, y[i]! - y[i - 1]!);
      d.push(total);
    }
    return d;
  }

  private rows(xName: string, yName: string): TrackPoint[] {
    const t = this.trajectory.column("t_s");
    const x = this.trajectory.column(xName);
    const y = this.trajectory.column(yName);
    const out: TrackPoint[] = [];
    const last = this.lastRow();
    for (let i = 0; i <= last; i++) {
      if (Number.isFinite(x[i]!) && Number.isFinite(y[i]!))
        out.push({ t_s: t[i]!, x_m: x[i]!, y_m: y[i]! });
    }
    return out;
  }
}
