// The shell's page: the run list, and for the run picked its map, latest frame, plots and
// replay. The page is opened as /?token=T; the server answers with its session cookie, and
// the page drops the token from the address bar so it is not bookmarked or shared.

import "./style.css";

import type { RunInfo, ServerEvaluation } from "./api";
import {
  ApiError,
  computeRanking,
  getFootprints,
  getMessages,
  getSummary,
  getEvaluation,
  getTrajectory,
  listRuns,
  thumbnailUrl,
} from "./api";
import "./comms";
import type { EvalRun } from "./evaluation";
import {
  ErrorPlot,
  RankingPlot,
  comparisonTable,
  errorCurve,
  evaluationTable,
  serverTable,
} from "./evaluation";
import { Flight } from "./flight";
import "./library";
import { COLOURS, FlightMap } from "./map";
import type { FrameAcquired } from "./messages";
import "./flights";
import { PAGES } from "./pages";
import { Plots, formatBytes } from "./plots";
import { drawTrackedPoints } from "./points";
import { ReceivedPanel } from "./received";
import { Replay, SPEEDS } from "./replay";

function byId<T extends HTMLElement>(id: string): T {
  const el = document.getElementById(id);
  if (!el) throw new Error(`the page has no #${id}`);
  return el as T;
}

const ui = {
  banner: byId<HTMLDivElement>("error-banner"),
  bannerText: byId<HTMLSpanElement>("error-text"),
  bannerClose: byId<HTMLButtonElement>("error-close"),
  runList: byId<HTMLUListElement>("run-list"),
  runsStatus: byId<HTMLParagraphElement>("runs-status"),
  placeholder: byId<HTMLParagraphElement>("placeholder"),
  run: byId<HTMLElement>("run"),
  title: byId<HTMLHeadingElement>("run-title"),
  facts: byId<HTMLDListElement>("run-facts"),
  play: byId<HTMLButtonElement>("replay-play"),
  speed: byId<HTMLSelectElement>("replay-speed"),
  seek: byId<HTMLInputElement>("replay-seek"),
  clock: byId<HTMLSpanElement>("replay-clock"),
  counter: byId<HTMLSpanElement>("frame-counter"),
  replayNote: byId<HTMLParagraphElement>("replay-note"),
  legend: byId<HTMLUListElement>("map-legend"),
  frameTitle: byId<HTMLHeadingElement>("frame-title"),
  thumbnail: byId<HTMLImageElement>("thumbnail"),
  trackedPoints: document.getElementById("tracked-points") as unknown as SVGSVGElement,
  thumbNone: byId<HTMLParagraphElement>("thumb-none"),
  frameInfo: byId<HTMLParagraphElement>("frame-info"),
  faults: byId<HTMLUListElement>("faults"),
  passList: byId<HTMLUListElement>("pass-list"),
  tabs: byId<HTMLElement>("run-tabs"),
  tabFlight: byId<HTMLAnchorElement>("tab-flight"),
  tabEvaluation: byId<HTMLAnchorElement>("tab-evaluation"),
  evaluation: byId<HTMLElement>("evaluation"),
  evalTitle: byId<HTMLHeadingElement>("eval-title"),
  evalTable: byId<HTMLTableElement>("eval-table"),
  evalPlotNote: byId<HTMLParagraphElement>("eval-plot-note"),
  evalServerTable: byId<HTMLTableElement>("eval-server-table"),
  compare: byId<HTMLElement>("compare"),
  compareTitle: byId<HTMLHeadingElement>("compare-title"),
  compareTable: byId<HTMLTableElement>("compare-table"),
  compareNotes: byId<HTMLOListElement>("compare-notes"),
  compareOpen: byId<HTMLButtonElement>("compare-open"),
  compareHint: byId<HTMLParagraphElement>("compare-hint"),
};

// ---- errors -------------------------------------------------------------------------------

function showError(text: string): void {
  ui.bannerText.textContent = text;
  ui.banner.hidden = false;
}

function errorText(err: unknown): string {
  if (err instanceof ApiError) return err.message;
  if (err instanceof Error) return `The page failed: ${err.message}`;
  return `The page failed: ${String(err)}`;
}

ui.bannerClose.addEventListener("click", () => {
  ui.banner.hidden = true;
});
window.addEventListener("error", (ev) => {
  // The browser's note that a resize took two frames is no failure.
  if (ev.message?.startsWith("ResizeObserver loop")) return;
  showError(`The page failed: ${ev.message}`);
});
window.addEventListener("unhandledrejection", (ev) => showError(errorText(ev.reason)));

// ---- formatting ---------------------------------------------------------------------------

function fmtDistance(m: number | null | undefined): string {
  if (m === null || m === undefined || !Number.isFinite(m)) return "–";
  return Math.abs(m) >= 1000
    ? `${(m / 1000).toFixed(m >= 10_000 ? 1 : 2)} km`
    : `${m.toFixed(0)} m`;
}

function fmtDuration(s: number | null | undefined): string {
  if (s === null || s === undefined || !Number.isFinite(s)) return "–";
  if (s < 120) return `${s.toFixed(0)} s`;
  const h = Math.floor(s / 3600);
  const m = Math.floor((s % 3600) / 60);
  return h > 0 ? `${h} h ${String(m).padStart(2, "0")} min` : `${m} min ${Math.round(s % 60)} s`;
}

function fmtUtc(iso: string | null | undefined): string {
  if (!iso) return "–";
  const m = /^(\d{4}-\d{2}-\d{2})T(\d{2}:\d{2})/.exec(iso);
  return m ? `${m[1]} ${m[2]} UTC` : iso;
}

function fmtClock(t_s: number): string {
  const sign = t_s < 0 ? "−" : "";
  const a = Math.abs(t_s);
  const h = Math.floor(a / 3600);
  const m = Math.floor((a % 3600) / 60);
  const s = Math.floor(a % 60);
  const mm = String(m).padStart(2, "0");
  const ss = String(s).padStart(2, "0");
  return `${sign}${h}:${mm}:${ss}`;
}

// ---- the run list -------------------------------------------------------------------------

let runs: RunInfo[] = [];
/** How often the run list is read again, milliseconds. */
const RUNS_REFRESH_MS = 10_000;

/** (Re)load the run list: the runs ticked for a comparison and the run picked stay so. */
async function loadRuns(): Promise<void> {
  const ticked = new Set(tickedRuns());
  const picked = ui.runList.querySelector<HTMLLIElement>("li.selected")?.dataset["run"] ?? null;
  try {
    runs = await listRuns();
  } catch (err) {
    ui.runsStatus.textContent = "The run list could not be loaded.";
    showError(errorText(err));
    return;
  }
  ui.runList.replaceChildren(
    ...runs.map((run) => {
      const li = document.createElement("li");
      li.dataset["testid"] = "run-item";
      li.dataset["run"] = run.id;
      const button = document.createElement("button");
      button.type = "button";
      button.className = "run-item";
      const name = document.createElement("span");
      name.className = "run-name";
      name.textContent = run.id;
      const scenario = document.createElement("span");
      scenario.className = "run-meta";
      scenario.textContent = `${run.name ?? "?"} · ${run.environment ?? "?"}`;
      const meta = document.createElement("span");
      meta.className = "run-meta";
      meta.textContent = run.problem
        ? run.problem
        : `${run.frames ?? "–"} frames · ${fmtDistance(run.distance_m)} · ${fmtUtc(run.created_utc)}`;
      if (run.problem) meta.classList.add("run-problem");
      button.append(name, scenario, meta);
      const record = run.has_record ? "" : ", no flight record";
      button.title = `run ${run.id}: ${run.environment ?? "?"}, flight start ${fmtUtc(run.start_utc)}, products ${run.products_level ?? "?"}${record}`;
      button.addEventListener("click", () => {
        location.hash = `run=${encodeURIComponent(run.id)}`;
      });
      // A tick to put the run in a comparison.
      const tick = document.createElement("label");
      tick.className = "compare-tick";
      tick.title = `compare run ${run.id} with others`;
      const box = document.createElement("input");
      box.type = "checkbox";
      box.dataset["testid"] = "compare-select";
      box.dataset["run"] = run.id;
      box.setAttribute("aria-label", `compare run ${run.id}`);
      box.disabled = Boolean(run.problem);
      box.checked = !box.disabled && ticked.has(run.id);
      box.addEventListener("change", updateCompareButton);
      tick.append(box);
      li.append(tick, button);
      return li;
    }),
  );
  ui.runsStatus.textContent =
    runs.length === 0 ? "No run folder yet: fly one with `ilp fly SCENARIO --out RUNS/NAME`." : "";
  ui.runsStatus.hidden = runs.length > 0;
  markSelected(picked);
  updateCompareButton();
}

function compareBoxes(): HTMLInputElement[] {
  return [...ui.runList.querySelectorAll<HTMLInputElement>("input[data-testid=compare-select]")];
}

function tickedRuns(): string[] {
  return compareBoxes()
    .filter((b) => b.checked)
    .map((b) => b.dataset["run"]!);
}

function updateCompareButton(): void {
  const n = tickedRuns().length;
  ui.compareOpen.disabled = n < 2;
  ui.compareHint.textContent =
    n < 2 ? "Tick two or more runs to compare them." : `${n} runs ticked.`;
}

function markSelected(id: string | null): void {
  for (const li of ui.runList.querySelectorAll<HTMLLIElement>("li")) {
    li.classList.toggle("selected", li.dataset["run"] === id);
    li.querySelector("button")?.setAttribute("aria-current", String(li.dataset["run"] === id));
  }
}

// ---- the run view -------------------------------------------------------------------------

let map: FlightMap | null = null;
let plots: Plots | null = null;
let flight: Flight | null = null;
let replay: Replay | null = null;
/** The run's "Received on the ground" panel (received.ts). */
let received: ReceivedPanel | null = null;
/** The frame picked on the map, shown until the replay brings a newer one. */
let pickedFrame: number | null = null;
let opening = 0;
/** The faults listed (the list is redrawn when their number changes). */
let faultCount = -1;
/** The seek slider is being dragged: the replay does not move it meanwhile. */
let seeking = false;

function views(): { map: FlightMap; plots: Plots } {
  if (!map) {
    map = new FlightMap(byId("map"), (frame) => {
      pickedFrame = frame;
      render();
    });
  }
  if (!plots) {
    plots = new Plots({
      altitude: byId("plot-altitude"),
      cycle: byId("plot-cycle"),
      richness: byId("plot-richness"),
      store: byId("plot-store"),
      passes: byId("plot-passes"),
    });
  }
  return { map, plots };
}

/** What the address's fragment asks for: `#run=ID`, `#run=ID&view=evaluation`, or
 * `#compare=ID,ID,...` (each id encoded, so a comma in one is no separator). */
type Route =
  | { kind: "none" }
  | { kind: "page"; name: string; params: Map<string, string> }
  | { kind: "run"; id: string; view: "flight" | "evaluation" }
  | { kind: "compare"; ids: string[] };

function routeFromHash(): Route {
  const raw = new Map<string, string>();
  for (const part of location.hash.replace(/^#/, "").split("&")) {
    const eq = part.indexOf("=");
    if (eq > 0) raw.set(part.slice(0, eq), part.slice(eq + 1));
  }
  const decode = (v: string): string | null => {
    try {
      return decodeURIComponent(v);
    } catch {
      return null;
    }
  };
  const first = location.hash.replace(/^#/, "").split("&")[0] ?? "";
  if (PAGES.has(first)) return { kind: "page", name: first, params: raw };
  const compare = raw.get("compare");
  if (compare !== undefined) {
    const ids = compare.split(",").map(decode);
    if (ids.every((id): id is string => id !== null && id !== "")) return { kind: "compare", ids };
  }
  const run = raw.get("run");
  const id = run === undefined ? null : decode(run);
  if (id === null || id === "") return { kind: "none" };
  return { kind: "run", id, view: raw.get("view") === "evaluation" ? "evaluation" : "flight" };
}

function runHash(id: string, view: "flight" | "evaluation"): string {
  return `#run=${encodeURIComponent(id)}${view === "evaluation" ? "&view=evaluation" : ""}`;
}

/** Show one of the views (the others hidden); the tabs with a run's two views. */
function showView(which: "placeholder" | "flight" | "evaluation" | "compare", id?: string): void {
  closePage();
  ui.placeholder.hidden = which !== "placeholder";
  ui.run.hidden = which !== "flight";
  ui.evaluation.hidden = which !== "evaluation";
  ui.compare.hidden = which !== "compare";
  ui.tabs.hidden = id === undefined || (which !== "flight" && which !== "evaluation");
  if (id !== undefined) {
    ui.tabFlight.href = runHash(id, "flight");
    ui.tabEvaluation.href = runHash(id, "evaluation");
  }
  for (const [tab, view] of [
    [ui.tabFlight, "flight"],
    [ui.tabEvaluation, "evaluation"],
  ] as const) {
    if (which === view) tab.setAttribute("aria-current", "page");
    else tab.removeAttribute("aria-current");
  }
}

/** The page shown (#flights, #library, ...), or null. */
let page: string | null = null;

function pageSection(name: string): HTMLElement {
  return byId<HTMLElement>(`page-${name}`);
}

function closePage(): void {
  if (page === null) return;
  PAGES.get(page)?.close?.();
  pageSection(page).hidden = true;
  page = null;
}

/** Show a page in place of the run views. */
async function openPage(name: string, params: Map<string, string>): Promise<void> {
  const p = PAGES.get(name);
  if (p === undefined) return;
  closeFlight();
  markSelected(null);
  showView("placeholder");
  ui.placeholder.hidden = true;
  page = name;
  for (const a of document.querySelectorAll<HTMLAnchorElement>(".topnav-link")) {
    if (a.hash === `#${name}`) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  const section = pageSection(name);
  section.hidden = false;
  document.title = `ILP shell: ${p.title}`;
  try {
    await p.open(section, params);
  } catch (err) {
    showError(`${p.title}: ${errorText(err)}`);
  }
}

/** Leave the flight view: its replay stopped, a run still loading dropped. */
function closeFlight(): void {
  opening++;
  replay?.stop();
  replay = null;
  flight = null;
}

async function openRun(id: string): Promise<void> {
  const mine = ++opening;
  replay?.stop();
  replay = null;
  markSelected(id);
  ui.placeholder.textContent = "Loading the run…";
  showView("placeholder");
  try {
    const run = runs.find((r) => r.id === id);
    // The summary first: it says whether the server knows the run at all.
    const summary = await getSummary(id);
    const info: RunInfo = run ?? {
      id,
      name: summary.scenario?.name ?? null,
      environment: summary.scenario?.environment ?? null,
      frames: summary.frames,
      created_utc: null,
      start_utc: summary.start_utc,
      duration_s: summary.duration_s,
      distance_m: summary.truth?.distance_m ?? null,
      has_record: true,
      products_level: null,
    };
    const [trajectory, footprints, messages] = await Promise.all([
      getTrajectory(id),
      getFootprints(id).catch((err: unknown) => {
        // A minimal run folder keeps no footprints.json.
        if (err instanceof ApiError && err.status === 404) return [];
        throw err;
      }),
      info.has_record ? getMessages(id) : Promise.resolve([]),
    ]);
    if (mine !== opening) return;
    flight = new Flight(info, summary, trajectory, footprints, messages);
  } catch (err) {
    if (mine !== opening) return;
    flight = null;
    showView("placeholder");
    ui.placeholder.textContent = `The run “${id}” could not be opened.`;
    showError(errorText(err));
    return;
  }
  pickedFrame = null;
  faultCount = -1;
  showView("flight", id);
  showFacts(flight);
  const [t0, t1] = flight.spanS;
  ui.seek.min = String(Math.floor(t0));
  ui.seek.max = String(Math.ceil(t1));
  ui.seek.value = ui.seek.max;
  ui.play.disabled = !flight.hasRecord;
  ui.speed.disabled = !flight.hasRecord;
  ui.seek.disabled = !flight.hasRecord;
  ui.replayNote.hidden = flight.hasRecord;
  ui.play.textContent = "▶ Replay";
  ui.play.dataset["state"] = "idle";
  const v = views();
  v.map.show(flight);
  void v.map.layers.show(id);
  received ??= new ReceivedPanel(byId("received-panel"));
  void received.show(id);
  replay = new Replay(id, Number(ui.speed.value), {
    message: (m) => {
      if (!flight) return;
      flight.add(m);
      if (m.kind === "frame_acquired") pickedFrame = null;
      // A pair went into the mosaic: the map's layers look again at the run's dem.tif.
      if (m.kind === "dem_tile_updated") v.map.layers.refresh();
      scheduleRender();
    },
    end: () => {
      scheduleRender();
    },
    error: (text) => showError(text),
    state: (state) => {
      ui.play.textContent =
        state === "playing" ? "❚❚ Pause" : state === "paused" ? "▶ Resume" : "▶ Replay";
      ui.play.dataset["state"] = state;
    },
  });
  render();
}

function showFacts(f: Flight): void {
  const s = f.summary;
  const est = s.estimate;
  const fused = est?.fused;
  const facts: [string, string][] = [
    ["frames", String(s.frames)],
    ["distance", fmtDistance(s.truth?.distance_m ?? f.run.distance_m)],
    ["duration", fmtDuration(s.duration_s)],
    ["flight start", fmtUtc(s.start_utc)],
    ["environment", `${s.scenario?.environment ?? f.run.environment}, seed ${s.seed}`],
  ];
  if (est?.available) {
    facts.push(["final nav. error", fmtDistance(est.horizontal_error_m?.final)]);
    const drift = est.drift_pct_of_distance_final;
    if (drift !== null && drift !== undefined)
      facts.push(["drift", `${drift.toFixed(2)} % of distance`]);
  }
  if (fused?.available) {
    facts.push(["fixes", `${fused.fixes_accepted ?? 0} of ${fused.fixes_attempted ?? 0} accepted`]);
  }
  if (s.downlink) {
    facts.push([
      "downlink",
      `${s.downlink.passes} pass${s.downlink.passes === 1 ? "" : "es"}, ${s.downlink.frames_returned} of ${s.downlink.frames} frames`,
    ]);
  }
  ui.title.textContent =
    f.run.name && f.run.name !== f.run.id ? `${f.run.id} · ${f.run.name}` : f.run.id;
  ui.facts.replaceChildren(
    ...facts.flatMap(([k, v]) => {
      const dt = document.createElement("dt");
      dt.textContent = k;
      const dd = document.createElement("dd");
      dd.textContent = v;
      return [dt, dd];
    }),
  );
}

// ---- the evaluation and the comparison ----------------------------------------------------

let evalPlot: ErrorPlot | null = null;
let comparePlot: ErrorPlot | null = null;
let rankingPlot: RankingPlot | null = null;

async function loadEvalRun(id: string): Promise<EvalRun> {
  const [summary, trajectory] = await Promise.all([getSummary(id), getTrajectory(id)]);
  return { id, summary, trajectory };
}

function runTitle(id: string, name: string | null | undefined): string {
  return name && name !== id ? `${id} · ${name}` : id;
}

async function openEvaluation(id: string): Promise<void> {
  closeFlight();
  const mine = opening;
  markSelected(id);
  ui.placeholder.textContent = "Loading the run’s evaluation…";
  showView("placeholder");
  let run: EvalRun;
  try {
    run = await loadEvalRun(id);
  } catch (err) {
    if (mine !== opening) return;
    ui.placeholder.textContent = `The run “${id}” could not be evaluated.`;
    showError(errorText(err));
    return;
  }
  if (mine !== opening) return;
  showView("evaluation", id);
  ui.evalTitle.textContent = `${runTitle(id, run.summary.scenario?.name)} · evaluation`;
  evaluationTable(ui.evalTable, run);
  ui.evalServerTable.replaceChildren();
  rankingPlot ??= new RankingPlot(byId("eval-ranking-plot"));
  rankingPlot.show(null);
  // The server's figures; the ranking's button posts, and its answer is shown the same way.
  const showServer = (ev: ServerEvaluation): void => {
    if (mine !== opening) return;
    run.ranking = ev.richness_ranking;
    evaluationTable(ui.evalTable, run);
    serverTable(ui.evalServerTable, ev, (button) => {
      button.disabled = true;
      button.textContent = "Ranking against the truth… (the terrain is rebuilt: up to a minute)";
      computeRanking(id)
        .then(showServer)
        .catch((err: unknown) => {
          button.disabled = false;
          button.textContent = "Rank against the truth";
          showError(errorText(err));
        });
    });
    rankingPlot?.show(ev.richness_ranking);
  };
  getEvaluation(id)
    .then(showServer)
    .catch((err: unknown) => showError(errorText(err)));
  evalPlot ??= new ErrorPlot(byId("eval-error-plot"), "eval-error-plot");
  evalPlot.show([run]);
  ui.evalPlotNote.textContent = curveNote(run);
}

/** What the error plot cannot show of a run, said plainly. */
function curveNote(run: EvalRun): string {
  const c = errorCurve(run.trajectory);
  const notes: string[] = [];
  const lost = c.relative.filter((v) => v === null).length;
  if (lost > 0) notes.push(`${lost} frame(s) without a relative estimate: gaps in its curve`);
  if (!c.fused) notes.push("trajectory.csv has no fused columns: no fused curve");
  return notes.join("; ");
}

async function openComparison(ids: string[]): Promise<void> {
  closeFlight();
  const mine = opening;
  markSelected(null);
  for (const box of compareBoxes()) box.checked = ids.includes(box.dataset["run"]!);
  updateCompareButton();
  if (ids.length < 2) {
    ui.placeholder.textContent = "A comparison needs two runs or more: tick them on the left.";
    showView("placeholder");
    return;
  }
  ui.placeholder.textContent = `Loading ${ids.length} runs…`;
  showView("placeholder");
  let loaded: EvalRun[];
  try {
    loaded = await Promise.all(ids.map(loadEvalRun));
  } catch (err) {
    if (mine !== opening) return;
    ui.placeholder.textContent = "The runs could not be compared.";
    showError(errorText(err));
    return;
  }
  if (mine !== opening) return;
  showView("compare");
  ui.compareTitle.textContent = `Comparison of ${loaded.map((r) => r.id).join(", ")}`;
  comparisonTable(ui.compareTable, loaded, ui.compareNotes);
  comparePlot ??= new ErrorPlot(byId("compare-error-plot"), "compare-error-plot");
  comparePlot.show(loaded);
  // Each run's ρ against the truth where the server has it (the table again once known).
  void Promise.allSettled(loaded.map((r) => getEvaluation(r.id))).then((answers) => {
    if (mine !== opening) return;
    answers.forEach((a, i) => {
      if (a.status === "fulfilled") loaded[i]!.ranking = a.value.richness_ranking;
    });
    comparisonTable(ui.compareTable, loaded, ui.compareNotes);
  });
}

let renderQueued = false;

function scheduleRender(): void {
  if (renderQueued) return;
  renderQueued = true;
  requestAnimationFrame(() => {
    renderQueued = false;
    render();
  });
}

function render(): void {
  if (!flight) return;
  const v = views();
  v.map.update(flight);
  v.plots.update(flight);
  renderFrame(flight);
  renderFaults(flight);
  renderClock();
  renderPasses(flight);
  const latest = flight.latestFrame();
  const last = flight.trajectory.length - 1;
  ui.counter.textContent = `frame ${latest ? latest.frame : "–"} / ${last >= 0 ? last : "–"}`;
  ui.counter.dataset["frame"] = latest ? String(latest.frame) : "";
  ui.counter.dataset["last"] = String(last);
}

/** The replay's clock on the slider and beside it (the server's pace, between messages too). */
function renderClock(): void {
  if (!flight) return;
  const [t0, t1] = flight.spanS;
  const playing = replay !== null && (replay.state === "playing" || replay.state === "paused");
  const shown = Number.isFinite(flight.nowS) ? flight.nowS : t1;
  const now = Math.min(Math.max(playing ? Math.max(replay!.clockS(), shown) : shown, t0), t1);
  if (!seeking) ui.seek.value = String(now);
  ui.clock.textContent = `t ${fmtClock(now)} / ${fmtClock(t1)}`;
}

setInterval(() => {
  if (replay?.state === "playing") renderClock();
}, 250);

function renderPasses(f: Flight): void {
  const ended = new Map(f.passEnds.map((e) => [e.pass_key, e]));
  const items = f.passStarts.map((start) => {
    const end = ended.get(start.pass_key);
    const li = document.createElement("li");
    const span = `${fmtUtc(start.aos_utc)}–${fmtUtc(end?.los_utc ?? start.los_utc).slice(11)}`;
    const what = end
      ? `${formatBytes(end.goodput_bytes)} delivered of ${formatBytes(start.planned_bytes)} planned, ` +
        `${end.products_confirmed} products confirmed${end.cut_short ? ", cut short" : ""}` +
        `${end.completed ? "" : ", work left"}`
      : `under way: ${formatBytes(start.planned_bytes)} planned of ${formatBytes(start.predicted_bytes)} predicted`;
    li.textContent = `${start.orbiter} · ${span} (t ${fmtClock(start.t_s)}) · ${what}`;
    return li;
  });
  if (items.length === 0) {
    const li = document.createElement("li");
    li.className = "hint";
    li.textContent = f.hasRecord
      ? "No relay pass so far."
      : "The run has no flight record (flight.mcap) to show its passes from.";
    items.push(li);
  }
  ui.passList.replaceChildren(...items);
}

ui.thumbnail.addEventListener("error", () => {
  // No thumbnail to show: a run without a flight record, or a frame the record lacks.
  ui.thumbnail.hidden = true;
  ui.thumbNone.hidden = false;
  ui.thumbNone.textContent = `No thumbnail of frame ${ui.thumbnail.dataset["frame"] ?? "?"}${
    flight?.hasRecord ? "" : " (the run has no flight record)"
  }.`;
});
ui.thumbnail.addEventListener("load", () => {
  ui.thumbnail.hidden = false;
  ui.thumbNone.hidden = true;
});

function renderFrame(f: Flight): void {
  const latest = f.latestFrame();
  const frame = pickedFrame ?? latest?.frame ?? null;
  ui.frameTitle.textContent =
    pickedFrame === null ? "Latest frame" : `Frame ${pickedFrame} (picked on the map)`;
  if (frame === null) {
    ui.thumbnail.hidden = true;
    ui.thumbNone.hidden = false;
    ui.thumbNone.textContent = "No frame yet.";
    ui.frameInfo.textContent = "";
    return;
  }
  const src = thumbnailUrl(f.run.id, frame);
  if (ui.thumbnail.getAttribute("src") !== src) {
    ui.thumbnail.dataset["frame"] = String(frame);
    ui.thumbnail.alt = `Thumbnail of frame ${frame}`;
    ui.thumbnail.src = src; // shown once loaded (or a note if it cannot be)
  } else if (ui.thumbnail.complete && ui.thumbnail.naturalWidth > 0) {
    ui.thumbnail.hidden = false;
    ui.thumbNone.hidden = true;
  }
  const message: FrameAcquired | undefined = f.frames.find((m) => m.frame === frame);
  const tracked = f.relative.find((m) => m.frame === frame)?.tracked_px;
  drawTrackedPoints(ui.trackedPoints, tracked, message?.image_cols ?? 0, message?.image_rows ?? 0);
  const row = f.trajectory.column("frame").indexOf(frame);
  const parts = [`frame ${frame}`];
  const t = message?.t_s ?? f.trajectory.column("t_s")[row];
  if (t !== undefined) parts.push(`t ${fmtClock(t)}`);
  if (message) {
    parts.push(
      message.altimeter_range_m === null
        ? "altimeter drop-out"
        : `altimeter ${fmtDistance(message.altimeter_range_m)}`,
      `next frame in ${message.cycle_s.toFixed(1)} s`,
      `${message.image_cols}×${message.image_rows} px (thumbnail ${message.thumbnail.cols}×${message.thumbnail.rows})`,
    );
  } else if (row >= 0) {
    parts.push(`height above ground ${fmtDistance(f.trajectory.column("true_height_agl_m")[row])}`);
  }
  ui.frameInfo.textContent = parts.join(" · ");
}

function renderFaults(f: Flight): void {
  if (f.faults.length === faultCount) return;
  faultCount = f.faults.length;
  if (f.faults.length === 0) {
    const li = document.createElement("li");
    li.className = "hint";
    li.textContent = "None so far.";
    ui.faults.replaceChildren(li);
    return;
  }
  ui.faults.replaceChildren(
    ...f.faults.slice(-8).map((m) => {
      const li = document.createElement("li");
      li.className = `fault fault-${m.severity}`;
      const frame = m.frame === null ? "" : `frame ${m.frame} · `;
      li.textContent = `${fmtClock(m.t_s)} · ${frame}${m.severity} ${m.code}: ${m.message}`;
      return li;
    }),
  );
}

// ---- the replay controls ------------------------------------------------------------------

function setupControls(): void {
  for (const s of SPEEDS) {
    const option = document.createElement("option");
    option.value = String(s);
    option.textContent = `×${s}`;
    ui.speed.append(option);
  }
  ui.speed.value = "10";
  ui.speed.addEventListener("change", () => replay?.setSpeed(Number(ui.speed.value)));
  ui.play.addEventListener("click", () => {
    if (!flight || !replay) return;
    if (replay.state === "playing") {
      replay.pause();
    } else if (replay.state === "paused") {
      replay.resume();
    } else {
      const [, t1] = flight.spanS;
      // From where the slider was put, or from the start when the view is at the end.
      const from = Number.isFinite(flight.nowS) && flight.nowS < t1 ? flight.nowS : 0;
      flight.showUpTo(from);
      pickedFrame = null;
      faultCount = -1;
      render();
      replay.start(from);
    }
  });
  ui.seek.addEventListener("input", () => {
    if (!flight) return;
    seeking = true;
    flight.showUpTo(Number(ui.seek.value));
    pickedFrame = null;
    faultCount = -1;
    scheduleRender();
  });
  ui.seek.addEventListener("change", () => {
    seeking = false;
    if (!flight || !replay) return;
    const t = Number(ui.seek.value);
    flight.showUpTo(t);
    faultCount = -1;
    replay.seek(t);
    render();
  });
  for (const [label, colour, dashed] of [
    ["true track", COLOURS.truth, false],
    ["relative navigation", COLOURS.relative, true],
    ["fused", COLOURS.fused, false],
    ["absolute fix, 2σ", COLOURS.fixAccepted, false],
    ["fix refused (window)", COLOURS.fixRefused, true],
    ["frame footprint", COLOURS.footprint, false],
  ] as const) {
    const li = document.createElement("li");
    const swatch = document.createElement("span");
    swatch.className = dashed ? "swatch dashed" : "swatch";
    // Set through the CSS object model, which the page's style policy allows.
    swatch.style.borderColor = colour;
    li.append(swatch, label);
    ui.legend.append(li);
  }
}

// ---- start --------------------------------------------------------------------------------

function dropToken(): void {
  const url = new URL(location.href);
  if (!url.searchParams.has("token")) return;
  url.searchParams.delete("token");
  history.replaceState(history.state, "", `${url.pathname}${url.search}${url.hash}`);
}

async function start(): Promise<void> {
  dropToken();
  setupControls();
  await loadRuns();
  ui.compareOpen.addEventListener("click", () => {
    const ids = tickedRuns();
    if (ids.length >= 2) location.hash = `compare=${ids.map(encodeURIComponent).join(",")}`;
  });
  const route = async (): Promise<void> => {
    const r = routeFromHash();
    if (r.kind !== "page") {
      document.title = "ILP shell";
      for (const a of document.querySelectorAll<HTMLAnchorElement>(".topnav-link")) {
        if (a.hash === "#runs") a.setAttribute("aria-current", "page");
        else a.removeAttribute("aria-current");
      }
    }
    if (r.kind === "page") await openPage(r.name, r.params);
    else if (r.kind === "compare") await openComparison(r.ids);
    else if (r.kind === "run" && r.view === "evaluation") await openEvaluation(r.id);
    else if (r.kind === "run") await openRun(r.id);
    else {
      closeFlight();
      markSelected(null);
      showView("placeholder");
      ui.placeholder.textContent = "Pick a run on the left to see its flight.";
    }
  };
  // New runs (a flight the shell flew, one written by `ilp fly`) appear as they are written.
  window.addEventListener("hashchange", () => void loadRuns().then(route));
  window.setInterval(() => {
    if (document.visibilityState === "visible") void loadRuns();
  }, RUNS_REFRESH_MS);
  window.addEventListener("resize", () => map?.resize());
  await route();
}

void start();
