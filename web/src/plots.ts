// The run's plots (uPlot, canvas): altitude and height above the ground, the cycle time against
// the on-board time budget, richness along the track, the store's occupancy and the relay
// passes. Each draws what a `Flight` shows up to its time on an x axis fixed to the whole run,
// so a replay fills it from the left.

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";

import type { Flight } from "./flight";
import { COLOURS } from "./map";
import type { PassEnded, PassStarted } from "./messages";

type Y = (number | null)[];

interface SeriesSpec {
  label: string;
  scale: string;
  stroke: string;
  width?: number;
  dash?: number[];
  fill?: string;
  points?: boolean;
  stepped?: boolean;
}

interface AxisSpec {
  scale: string;
  label: string;
  /** 1: right (the second axis), 3: left. */
  side: 1 | 3;
  values?: (v: number) => string;
  log?: boolean;
  range?: [number, number];
}

interface PlotSpec {
  testid: string;
  xLabel: string;
  axes: AxisSpec[];
  series: SeriesSpec[];
}

const HEIGHT_PX = 190;

/** One uPlot chart in `container`, resized with it. */
class Plot {
  private readonly chart: uPlot;
  private readonly container: HTMLElement;
  private xRange: [number, number] = [0, 1];

  constructor(container: HTMLElement, spec: PlotSpec) {
    this.container = container;
    container.dataset["testid"] = spec.testid;
    const scales: uPlot.Scales = {
      x: { time: false, range: () => this.xRange },
    };
    for (const a of spec.axes) {
      const scale: uPlot.Scale = a.log ? { distr: 3, log: 10 } : {};
      if (a.range) {
        const fixed = a.range;
        scale.range = () => fixed;
      } else if (a.log) {
        scale.range = (_u, min, max) =>
          Number.isFinite(min) && Number.isFinite(max) && min > 0
            ? uPlot.rangeLog(min, max, 10, true)
            : [0.01, 100];
      }
      scales[a.scale] = scale;
    }
    const stepped = uPlot.paths.stepped?.({ align: 1 });
    const opts: uPlot.Options = {
      width: Math.max(container.clientWidth, 240),
      height: HEIGHT_PX,
      scales,
      legend: { live: true },
      cursor: { drag: { x: false, y: false } },
      axes: [
        { label: spec.xLabel, labelSize: 18, size: 36 },
        ...spec.axes.map((a): uPlot.Axis => ({
          scale: a.scale,
          label: a.label,
          labelSize: 18,
          side: a.side,
          size: 58,
          grid: { show: a.side === 3 },
          ...(a.values ? { values: (_u: uPlot, splits: number[]) => splits.map(a.values!) } : {}),
        })),
      ],
      series: [
        { label: spec.xLabel },
        ...spec.series.map((s): uPlot.Series => ({
          label: s.label,
          scale: s.scale,
          stroke: s.stroke,
          width: s.width ?? 1.5,
          spanGaps: false,
          ...(s.dash ? { dash: s.dash } : {}),
          ...(s.fill ? { fill: s.fill } : {}),
          ...(s.stepped && stepped ? { paths: stepped } : {}),
          points: { show: s.points ?? false, size: 5, fill: s.stroke },
        })),
      ],
    };
    const empty: uPlot.AlignedData = [[], ...spec.series.map(() => [])];
    this.chart = new uPlot(opts, empty, container);
    // Resized on the next frame, not inside the observer's callback (no resize loop).
    new ResizeObserver(() =>
      requestAnimationFrame(() => {
        const width = Math.max(container.clientWidth, 240);
        if (width !== this.chart.width) this.chart.setSize({ width, height: HEIGHT_PX });
      }),
    ).observe(container);
  }

  set(x: number[], ys: Y[], xRange: [number, number]): void {
    this.xRange = xRange[1] > xRange[0] ? xRange : [xRange[0], xRange[0] + 1];
    this.chart.setData([x, ...ys] as uPlot.AlignedData);
    this.container.dataset["points"] = String(x.length);
  }
}

const minutes = (t_s: number): number => t_s / 60;

/** Bytes with a unit a person reads (1000-based). */
export function formatBytes(v: number): string {
  const a = Math.abs(v);
  if (a >= 1e9) return `${(v / 1e9).toFixed(a >= 1e10 ? 0 : 1)} GB`;
  if (a >= 1e6) return `${(v / 1e6).toFixed(a >= 1e7 ? 0 : 1)} MB`;
  if (a >= 1e3) return `${(v / 1e3).toFixed(a >= 1e4 ? 0 : 1)} kB`;
  return `${v.toFixed(0)} B`;
}

/** Milliseconds since 1970 of an ISO 8601 UTC time (fractions past milliseconds dropped). */
function utcMs(iso: string): number {
  return Date.parse(iso.replace(/(\.\d{3})\d+/, "$1"));
}

export class Plots {
  private readonly altitude: Plot;
  private readonly cycle: Plot;
  private readonly richness: Plot;
  private readonly store: Plot;
  private readonly passes: Plot;

  constructor(
    containers: Record<"altitude" | "cycle" | "richness" | "store" | "passes", HTMLElement>,
  ) {
    const time = "flight time (min)";
    this.altitude = new Plot(containers.altitude, {
      testid: "plot-altitude",
      xLabel: time,
      axes: [
        { scale: "alt", label: "altitude (m)", side: 3 },
        { scale: "agl", label: "above ground (m)", side: 1 },
      ],
      series: [
        {
          label: "altitude above datum, true",
          scale: "alt",
          stroke: COLOURS.truth,
          width: 2,
          points: true,
        },
        { label: "altitude, relative nav.", scale: "alt", stroke: COLOURS.relative, dash: [6, 4] },
        { label: "altitude, fused", scale: "alt", stroke: COLOURS.fused },
        {
          label: "height above ground, true",
          scale: "agl",
          stroke: "#7b1fa2",
          width: 2,
          points: true,
        },
        { label: "altimeter range", scale: "agl", stroke: "#ab47bc", dash: [2, 3], points: true },
      ],
    });
    this.cycle = new Plot(containers.cycle, {
      testid: "plot-cycle",
      xLabel: time,
      axes: [{ scale: "s", label: "s (log scale)", side: 3, log: true }],
      series: [
        {
          label: "cycle (time to next frame)",
          scale: "s",
          stroke: "#455a64",
          width: 2,
          stepped: true,
        },
        { label: "on-board time of the step", scale: "s", stroke: "#ef6c00", points: true },
      ],
    });
    this.richness = new Plot(containers.richness, {
      testid: "plot-richness",
      xLabel: "distance along the track (km)",
      axes: [{ scale: "r", label: "richness", side: 3, range: [0, 1] }],
      series: [
        { label: "richness of the frame", scale: "r", stroke: "#00897b", width: 2, points: true },
      ],
    });
    this.store = new Plot(containers.store, {
      testid: "plot-store",
      xLabel: time,
      axes: [
        { scale: "b", label: "stored", side: 3, values: formatBytes },
        { scale: "n", label: "products pending", side: 1 },
      ],
      series: [
        {
          label: "stored bytes",
          scale: "b",
          stroke: "#5e35b1",
          width: 2,
          fill: "rgba(94,53,177,0.12)",
          stepped: true,
        },
        { label: "products pending", scale: "n", stroke: "#8d6e63", dash: [4, 3], stepped: true },
      ],
    });
    this.passes = new Plot(containers.passes, {
      testid: "plot-passes",
      xLabel: time,
      axes: [{ scale: "b", label: "bytes", side: 3, values: formatBytes }],
      series: [
        {
          label: "planned for the pass",
          scale: "b",
          stroke: "#90a4ae",
          dash: [4, 3],
          stepped: true,
        },
        {
          label: "delivered (goodput)",
          scale: "b",
          stroke: "#2e7d32",
          width: 2,
          fill: "rgba(46,125,50,0.25)",
          stepped: true,
        },
      ],
    });
  }

  update(flight: Flight): void {
    const [f0, f1] = flight.framesSpanS;
    const [s0, s1] = flight.spanS;
    const frameRange: [number, number] = [minutes(f0), minutes(f1)];
    const runRange: [number, number] = [minutes(s0), minutes(s1)];
    const tr = flight.trajectory;
    const last = flight.lastRow();
    const upTo = (c: string): Y =>
      tr
        .column(c)
        .slice(0, last + 1)
        .map(finite);
    const alt = flight.hasRecord ? this.recordAltitudes(flight) : null;
    this.altitude.set(
      tr
        .column("t_s")
        .slice(0, last + 1)
        .map(minutes),
      [
        upTo("true_alt_m"),
        alt ? alt.relative : upTo("est_alt_m"),
        alt ? alt.fused : upTo("fused_alt_m"),
        upTo("true_height_agl_m"),
        upTo("altimeter_range_m"),
      ],
      frameRange,
    );

    // The record's time budgets; without a record, trajectory.csv's cycles (no on-board time).
    const budgets = flight.hasRecord
      ? flight.budgets
      : tr
          .column("t_s")
          .slice(0, last + 1)
          .map((t_s, i) => ({ t_s, cycle_s: tr.column("cycle_s")[i]!, onboard_s: 0 }));
    const cycleX = budgets.map((b) => minutes(b.t_s));
    const cycles: Y = budgets.map((b) => finite(b.cycle_s));
    const onboard: Y = budgets.map((b) => (b.onboard_s > 0 ? b.onboard_s : null));
    const lastBudget = budgets[budgets.length - 1];
    if (lastBudget) {
      // The last step's cycle held to the next frame.
      cycleX.push(minutes(lastBudget.t_s + lastBudget.cycle_s));
      cycles.push(lastBudget.cycle_s);
      onboard.push(null);
    }
    this.cycle.set(
      cycleX,
      [cycles, onboard],
      // To the end of the last frame's cycle.
      [minutes(f0), minutes(f1 + lastFinite(tr.column("cycle_s")))],
    );

    const along = flight.distanceAlongM();
    const rowOf = new Map<number, number>();
    tr.column("frame").forEach((frame, i) => rowOf.set(frame, i));
    // The record's assessments; without a record, trajectory.csv's richness column.
    const assessed = flight.hasRecord
      ? flight.richness
      : tr
          .column("frame")
          .slice(0, last + 1)
          .map((frame, i) => ({ frame, richness: finite(tr.column("richness")[i]!) }));
    const rated = assessed
      .map((r) => ({ d: along[rowOf.get(r.frame) ?? -1], r: r.richness }))
      .filter((p): p is { d: number; r: number | null } => p.d !== undefined)
      .sort((a, b) => a.d - b.d);
    const total = along.length > 0 ? along[along.length - 1]! : 1;
    this.richness.set(
      rated.map((p) => p.d / 1000),
      [rated.map((p) => p.r)],
      [0, Math.max(total / 1000, 0.001)],
    );

    const store = flight.store;
    const storeX = store.map((s) => minutes(s.t_s));
    const stored: Y = store.map((s) => s.stored_bytes);
    const pending: Y = store.map((s) => s.pending_products);
    const lastStore = store[store.length - 1];
    const nowMin = minutes(Number.isFinite(flight.nowS) ? flight.nowS : s1);
    if (lastStore && nowMin > minutes(lastStore.t_s)) {
      // The store as the last report left it, up to now.
      storeX.push(nowMin);
      stored.push(lastStore.stored_bytes);
      pending.push(lastStore.pending_products);
    }
    this.store.set(storeX, [stored, pending], runRange);

    const steps = passSteps(flight.passStarts, flight.passEnds);
    this.passes.set(
      steps.x.map(minutes),
      [steps.planned, steps.delivered],
      [runRange[0], Math.max(runRange[1], ...steps.x.map(minutes))],
    );
  }

  /** The record's relative and fused altitudes on trajectory.csv's rows (by frame). */
  private recordAltitudes(flight: Flight): { relative: Y; fused: Y } {
    const frames = flight.trajectory.column("frame").slice(0, flight.lastRow() + 1);
    const rel = new Map<number, number>();
    for (const m of flight.relative) if (m.pose) rel.set(m.frame, m.pose.p_cam_in_world_m[2]);
    const fused = new Map<number, number>();
    for (const m of flight.fused) fused.set(m.frame, m.pose.p_cam_in_world_m[2]);
    return {
      relative: frames.map((f) => rel.get(f) ?? null),
      fused: frames.map((f) => fused.get(f) ?? null),
    };
  }
}

function lastFinite(values: number[]): number {
  for (let i = values.length - 1; i >= 0; i--) if (Number.isFinite(values[i]!)) return values[i]!;
  return 0;
}

function finite(v: number): number | null {
  return Number.isFinite(v) ? v : null;
}

/**
 * The passes as steps over flight time: each pass's bytes held from its AOS to its LOS, zero
 * between passes. A pass under way has its plan but nothing delivered yet.
 */
function passSteps(
  starts: PassStarted[],
  ends: PassEnded[],
): { x: number[]; planned: Y; delivered: Y } {
  const ended = new Map(ends.map((e) => [e.pass_key, e]));
  const rows: { aos: number; los: number; planned: number; delivered: number | null }[] = [];
  for (const s of starts) {
    const e = ended.get(s.pass_key);
    const aos = s.t_s;
    const los = e ? e.t_s : aos + (utcMs(s.los_utc) - utcMs(s.aos_utc)) / 1000;
    rows.push({ aos, los, planned: s.planned_bytes, delivered: e ? e.goodput_bytes : null });
  }
  for (const e of ends) {
    if (starts.some((s) => s.pass_key === e.pass_key)) continue;
    // The record's window began after the pass's start: take its AOS from the end.
    const aos = e.t_s - (utcMs(e.los_utc) - utcMs(e.aos_utc)) / 1000;
    rows.push({ aos, los: e.t_s, planned: e.goodput_bytes, delivered: e.goodput_bytes });
  }
  rows.sort((a, b) => a.aos - b.aos);
  const x: number[] = [];
  const planned: Y = [];
  const delivered: Y = [];
  for (const r of rows) {
    x.push(r.aos, r.los);
    planned.push(r.planned, 0);
    delivered.push(r.delivered, r.delivered === null ? null : 0);
  }
  return { x, planned, delivered };
}
