// The comms window function's page (#comms): an editor of the rule the flight plans its
// relay passes with (fixed windows, a periodic rule, or passes predicted from orbiters), the
// track the balloon will fly, and the timeline of the windows the rule gives with the bytes
// the flight would predict for each (POST /api/comms/timeline). The rule goes up to a running
// flight as a comms_windows uplink (POST /api/flights/{id}/uplink).

import { el, svg } from "./dom";
import { ApiError, getJson, postJson } from "./api";
import { PAGES } from "./pages";
import { runningFlight, sendUplink, uplinkText } from "./uplink";
import { formatBytes } from "./plots";

/** A rule as the comms_windows uplink's `function` (ilp.messages.commands). */
export type CommsRule =
  | {
      rule: "fixed";
      windows: { aos_utc: string; los_utc: string; rate_kbps: number | string }[];
    }
  | {
      rule: "periodic";
      first_aos_utc: string;
      period_s: number | string;
      duration_s: number | string;
      rate_kbps: number | string;
    }
  | { rule: "predicted"; orbiters: string[]; min_elevation_deg: number | string };

type RuleKind = CommsRule["rule"];

interface OrbiterInfo {
  name: string;
  long_name: string;
  description: string;
}

interface Defaults {
  scenario: string;
  start_utc: string;
  lat_deg: number;
  lon_deg: number;
  alt_m: number;
  speed_mps: number;
  toward_deg: number;
  function: CommsRule | null;
  margin: number;
}

/** One window of the timeline, as the server gives it. */
export interface CommsWindowInfo {
  source: string;
  aos_utc: string;
  los_utc: string;
  duration_s: number;
  max_elevation_deg: number | null;
  t_max_utc: string | null;
  range_km: number | null;
  rate_kbps: { min: number; max: number; mean: number };
  rate_profile: [number, number][];
  predicted_bytes: number;
  plannable_bytes: number;
  held_back_bytes: number;
  flown: boolean;
}

interface Totals {
  windows: number;
  flown: number;
  contact_s: number;
  predicted_bytes: number;
  plannable_bytes: number;
  held_back_bytes: number;
}

/** The answer of POST /api/comms/timeline. */
export interface CommsTimeline {
  start_utc: string;
  end_utc: string;
  margin: number;
  sources: string[];
  windows: CommsWindowInfo[];
  totals: Totals & { by_source: Record<string, Totals> };
  uplink: { kind: "comms_windows"; function: CommsRule };
}

/** A flight's reported track, for the timeline over the current track. */
export interface ReportedTrack {
  /** The flight's t = 0, ISO 8601 UTC. */
  epochUtc: string;
  /** (t_s, lat_deg, lon_deg, alt_m above the sphere), t_s increasing. */
  points: [number, number, number, number][];
}

/** Rows of the window table shown (the totals are always of all of them). */
const TABLE_ROWS = 500;
const SOURCE_COLOURS: Record<string, string> = {
  MRO: "#1565c0",
  ODY: "#2e7d32",
  TGO: "#ef6c00",
  window: "#6a1b9a",
  periodic: "#00838f",
};

// ---- small DOM helpers ----------------------------------------------------------------------

/** A labelled input (text), its testid, into a parent. */
function field(
  parent: HTMLElement,
  label: string,
  testid: string,
  path: string,
  unit = "",
): HTMLInputElement {
  const wrap = el("label", { class: "comms-field" });
  wrap.append(el("span", { class: "comms-label" }, label));
  const input = el("input", { type: "text", "data-testid": testid, "data-path": path });
  wrap.append(input);
  if (unit) wrap.append(el("span", { class: "unit" }, unit));
  parent.append(wrap);
  return input;
}

/** A number as the server should read it: a number when it is one, else the text as typed
 * (so the server's error names the field and shows what was given). */
function num(input: HTMLInputElement): number | string {
  const text = input.value.trim();
  const v = Number(text);
  return text !== "" && Number.isFinite(v) ? v : text;
}

function isoShort(iso: string): string {
  return iso
    .replace("T", " ")
    .replace(/\.\d+Z$/, "Z")
    .replace(/Z$/, " UTC");
}

function utcMs(iso: string): number {
  return Date.parse(iso.replace(/(\.\d{3})\d+/, "$1"));
}

function minutes(s: number): string {
  return s >= 3600 ? `${(s / 3600).toFixed(2)} h` : `${(s / 60).toFixed(1)} min`;
}

// ---- the editor ------------------------------------------------------------------------------

interface FixedRow {
  row: HTMLTableRowElement;
  aos: HTMLInputElement;
  los: HTMLInputElement;
  rate: HTMLInputElement;
}

interface Ui {
  section: HTMLElement;
  ruleRadios: Map<RuleKind, HTMLInputElement>;
  panels: Map<RuleKind, HTMLElement>;
  fixedBody: HTMLTableSectionElement;
  fixedRows: FixedRow[];
  firstAos: HTMLInputElement;
  period: HTMLInputElement;
  duration: HTMLInputElement;
  rate: HTMLInputElement;
  orbiterList: HTMLElement;
  orbiters: Map<string, HTMLInputElement>;
  mask: HTMLInputElement;
  trackKind: HTMLSelectElement;
  lat: HTMLInputElement;
  lon: HTMLInputElement;
  alt: HTMLInputElement;
  speed: HTMLInputElement;
  toward: HTMLInputElement;
  start: HTMLInputElement;
  spanH: HTMLInputElement;
  margin: HTMLInputElement;
  show: HTMLButtonElement;
  send: HTMLButtonElement;
  error: HTMLElement;
  sendStatus: HTMLElement;
  status: HTMLElement;
  timeline: HTMLElement;
  table: HTMLTableElement;
}

let ui: Ui | null = null;
let reported: ReportedTrack | null = null;
let params = new Map<string, string>();
let generation = 0;

function addFixedRow(u: Ui, aos = "", los = "", rate = "64"): void {
  const row = el("tr", { "data-testid": "comms-fixed-row" });
  const cell = (input: HTMLInputElement): void => {
    const td = el("td");
    td.append(input);
    row.append(td);
  };
  const aosIn = el("input", { type: "text", "data-testid": "comms-fixed-aos" });
  const losIn = el("input", { type: "text", "data-testid": "comms-fixed-los" });
  const rateIn = el("input", { type: "text", "data-testid": "comms-fixed-rate" });
  aosIn.value = aos;
  losIn.value = los;
  rateIn.value = rate;
  cell(aosIn);
  cell(losIn);
  cell(rateIn);
  const remove = el("button", { type: "button", "data-testid": "comms-fixed-remove" }, "Remove");
  const entry: FixedRow = { row, aos: aosIn, los: losIn, rate: rateIn };
  remove.addEventListener("click", () => {
    u.fixedRows = u.fixedRows.filter((r) => r !== entry);
    row.remove();
    numberFixedRows(u);
  });
  const td = el("td");
  td.append(remove);
  row.append(td);
  u.fixedBody.append(row);
  u.fixedRows.push(entry);
  numberFixedRows(u);
}

/** Each row's inputs carry their field's path, for the server's errors. */
function numberFixedRows(u: Ui): void {
  u.fixedRows.forEach((r, k) => {
    r.aos.dataset["path"] = `function.fixed.windows.${k}.aos_utc`;
    r.los.dataset["path"] = `function.fixed.windows.${k}.los_utc`;
    r.rate.dataset["path"] = `function.fixed.windows.${k}.rate_kbps`;
  });
}

function chosenRule(u: Ui): RuleKind {
  for (const [kind, radio] of u.ruleRadios) if (radio.checked) return kind;
  return "periodic";
}

function showRulePanel(u: Ui): void {
  const kind = chosenRule(u);
  for (const [k, panel] of u.panels) panel.hidden = k !== kind;
}

function build(section: HTMLElement): Ui {
  section.replaceChildren();
  const head = el("div", { class: "run-head" });
  head.append(el("h2", { "data-testid": "comms-title" }, "Comms window function"));
  section.append(head);
  section.append(
    el(
      "p",
      { class: "hint" },
      "The windows the flight plans its relay passes in: fixed windows, a periodic rule, or " +
        "passes predicted from orbiters over the balloon's track. The timeline shows each " +
        "window with the bytes the flight would predict for it, and the share its planner " +
        "holds back (the margin).",
    ),
  );
  const editor = el("div", { class: "comms-editor" });
  section.append(editor);

  // The rule.
  const rulePanel = el("section", { class: "panel comms-rule" });
  rulePanel.append(el("h3", {}, "Rule"));
  const choice = el("div", { class: "comms-choice", role: "radiogroup" });
  const ruleRadios = new Map<RuleKind, HTMLInputElement>();
  for (const [kind, label] of [
    ["fixed", "Fixed windows"],
    ["periodic", "Periodic rule"],
    ["predicted", "Predicted passes"],
  ] as const) {
    const l = el("label", { class: "comms-radio" });
    const r = el("input", {
      type: "radio",
      name: "comms-rule",
      value: kind,
      "data-testid": `comms-rule-${kind}`,
    });
    l.append(r, document.createTextNode(` ${label}`));
    choice.append(l);
    ruleRadios.set(kind, r);
  }
  rulePanel.append(choice);

  const panels = new Map<RuleKind, HTMLElement>();
  // Fixed windows: rows of AOS, LOS, rate.
  const fixed = el("div", { "data-testid": "comms-fixed" });
  const fixedTable = el("table", { class: "comms-fixed-table" });
  const fh = el("tr");
  for (const h of ["AOS (UTC)", "LOS (UTC)", "rate (kbit/s)", ""]) fh.append(el("th", {}, h));
  fixedTable.append(el("thead"));
  fixedTable.tHead?.append(fh);
  const fixedBody = el("tbody");
  fixedTable.append(fixedBody);
  const addRow = el("button", { type: "button", "data-testid": "comms-fixed-add" }, "Add a window");
  fixed.append(fixedTable, addRow);
  panels.set("fixed", fixed);
  // Periodic.
  const periodic = el("div", { class: "comms-fields", "data-testid": "comms-periodic" });
  const firstAos = field(
    periodic,
    "First AOS",
    "comms-periodic-first-aos",
    "function.periodic.first_aos_utc",
    "UTC",
  );
  const period = field(
    periodic,
    "Period",
    "comms-periodic-period",
    "function.periodic.period_s",
    "s",
  );
  const duration = field(
    periodic,
    "Duration",
    "comms-periodic-duration",
    "function.periodic.duration_s",
    "s",
  );
  const rate = field(
    periodic,
    "Rate",
    "comms-periodic-rate",
    "function.periodic.rate_kbps",
    "kbit/s",
  );
  panels.set("periodic", periodic);
  // Predicted passes.
  const predicted = el("div", { "data-testid": "comms-predicted" });
  const orbiterList = el("div", {
    class: "comms-orbiters",
    "data-testid": "comms-orbiters",
    "data-path": "function.predicted.orbiters",
  });
  predicted.append(orbiterList);
  const maskWrap = el("div", { class: "comms-fields" });
  const mask = field(
    maskWrap,
    "Elevation mask",
    "comms-mask",
    "function.predicted.min_elevation_deg",
    "°",
  );
  predicted.append(maskWrap);
  panels.set("predicted", predicted);
  for (const p of panels.values()) rulePanel.append(p);
  editor.append(rulePanel);

  // The track and the span.
  const trackPanel = el("section", { class: "panel comms-track" });
  trackPanel.append(el("h3", {}, "Track and span"));
  const kindWrap = el("label", { class: "comms-field" });
  kindWrap.append(el("span", { class: "comms-label" }, "Track"));
  const trackKind = el("select", { "data-testid": "comms-track-kind" });
  trackKind.append(
    el("option", { value: "drift" }, "planned: the start and the forecast drift"),
    el("option", { value: "points", disabled: "" }, "current: the flight's reported track"),
  );
  kindWrap.append(trackKind);
  trackPanel.append(kindWrap);
  const tf = el("div", { class: "comms-fields" });
  const lat = field(tf, "Latitude", "comms-lat", "track.drift.lat_deg", "°N");
  const lon = field(tf, "Longitude", "comms-lon", "track.drift.lon_deg", "°E");
  const alt = field(tf, "Altitude", "comms-alt", "track.drift.alt_m", "m (sphere)");
  const speed = field(tf, "Drift speed", "comms-speed", "track.drift.speed_mps", "m/s");
  const toward = field(tf, "Toward", "comms-toward", "track.drift.toward_deg", "° from north");
  const start = field(tf, "Start", "comms-start", "start_utc", "UTC");
  const spanH = field(tf, "Span", "comms-span", "duration_s", "hours");
  const margin = field(tf, "Margin held back", "comms-margin", "margin", "(0 to 1)");
  trackPanel.append(tf);
  editor.append(trackPanel);

  const actions = el("div", { class: "comms-actions" });
  const show = el("button", { type: "button", "data-testid": "comms-show" }, "Show timeline");
  const send = el(
    "button",
    { type: "button", "data-testid": "comms-send" },
    "Send up to the running flight",
  );
  actions.append(show, send);
  section.append(actions);
  const error = el("p", { class: "comms-error", "data-testid": "comms-error", role: "alert" });
  error.hidden = true;
  const sendStatus = el("p", { class: "hint", "data-testid": "comms-send-status" });
  const status = el("p", { class: "hint", "data-testid": "comms-status" });
  section.append(error, sendStatus, status);

  const result = el("section", { class: "panel comms-result" });
  result.append(el("h3", {}, "Timeline"));
  const timeline = el("div", { class: "comms-timeline-box" });
  result.append(timeline);
  const table = el("table", { class: "eval-table comms-table", "data-testid": "comms-table" });
  result.append(table);
  section.append(result);

  const u: Ui = {
    section,
    ruleRadios,
    panels,
    fixedBody,
    fixedRows: [],
    firstAos,
    period,
    duration,
    rate,
    orbiterList,
    orbiters: new Map(),
    mask,
    trackKind,
    lat,
    lon,
    alt,
    speed,
    toward,
    start,
    spanH,
    margin,
    show,
    send,
    error,
    sendStatus,
    status,
    timeline,
    table,
  };
  for (const r of ruleRadios.values()) r.addEventListener("change", () => showRulePanel(u));
  addRow.addEventListener("click", () => addFixedRow(u));
  trackKind.addEventListener("change", () => trackLabels(u));
  show.addEventListener("click", () => void showTimeline());
  send.addEventListener("click", () => void sendFromButton());
  return u;
}

/** The drift fields are the start of the planned track, or the forecast after the current. */
function trackLabels(u: Ui): void {
  const current = u.trackKind.value === "points";
  for (const input of [u.lat, u.lon, u.alt]) {
    const label = input.parentElement;
    if (label) label.hidden = current;
  }
  u.speed.dataset["path"] = current ? "track.points.speed_mps" : "track.drift.speed_mps";
  u.toward.dataset["path"] = current ? "track.points.toward_deg" : "track.drift.toward_deg";
}

function fillOrbiters(u: Ui, orbiters: OrbiterInfo[], ticked: string[]): void {
  u.orbiterList.replaceChildren();
  u.orbiters.clear();
  const upper = ticked.map((n) => n.toUpperCase());
  for (const o of orbiters) {
    const l = el("label", { class: "comms-orbiter" });
    const box = el("input", { type: "checkbox", "data-testid": "comms-orbiter", value: o.name });
    box.checked = upper.includes(o.name.toUpperCase());
    l.append(box, document.createTextNode(` ${o.name}`));
    l.append(el("span", { class: "unit" }, ` ${o.long_name}: ${o.description}`));
    u.orbiterList.append(l);
    u.orbiters.set(o.name, box);
  }
}

function isoPlus(iso: string, s: number): string {
  return new Date(utcMs(iso) + s * 1000).toISOString().replace(/\.000Z$/, "Z");
}

function fill(u: Ui, d: Defaults | null, orbiters: OrbiterInfo[]): void {
  const start = d?.start_utc.replace(/\.000Z$/, "Z") ?? new Date().toISOString().slice(0, 19) + "Z";
  u.start.value = start;
  u.spanH.value = "24";
  u.margin.value = String(d?.margin ?? 0.15);
  u.lat.value = String(d?.lat_deg ?? 0);
  u.lon.value = String(d?.lon_deg ?? 0);
  u.alt.value = String(d?.alt_m ?? 0);
  u.speed.value = String(d?.speed_mps ?? 0);
  u.toward.value = String(d?.toward_deg ?? 0);
  // Each rule starts from the scenario's when it has one of that kind, else an example.
  const f = d?.function ?? null;
  u.firstAos.value = f?.rule === "periodic" ? f.first_aos_utc : isoPlus(start, 1800);
  u.period.value = f?.rule === "periodic" ? String(f.period_s) : "7200";
  u.duration.value = f?.rule === "periodic" ? String(f.duration_s) : "600";
  u.rate.value = f?.rule === "periodic" ? String(f.rate_kbps) : "128";
  if (f?.rule === "fixed") {
    for (const w of f.windows) addFixedRow(u, w.aos_utc, w.los_utc, String(w.rate_kbps));
  } else {
    addFixedRow(u, isoPlus(start, 3600), isoPlus(start, 4200), "64");
  }
  fillOrbiters(u, orbiters, f?.rule === "predicted" ? f.orbiters : orbiters.map((o) => o.name));
  u.mask.value = f?.rule === "predicted" ? String(f.min_elevation_deg) : "10";
  const kind: RuleKind = f?.rule ?? "predicted";
  const radio = u.ruleRadios.get(kind);
  if (radio) radio.checked = true;
  showRulePanel(u);
  trackLabels(u);
}

function ruleOf(u: Ui): CommsRule {
  switch (chosenRule(u)) {
    case "fixed":
      return {
        rule: "fixed",
        windows: u.fixedRows.map((r) => ({
          aos_utc: r.aos.value.trim(),
          los_utc: r.los.value.trim(),
          rate_kbps: num(r.rate),
        })),
      };
    case "periodic":
      return {
        rule: "periodic",
        first_aos_utc: u.firstAos.value.trim(),
        period_s: num(u.period),
        duration_s: num(u.duration),
        rate_kbps: num(u.rate),
      };
    case "predicted":
      return {
        rule: "predicted",
        orbiters: [...u.orbiters].filter(([, box]) => box.checked).map(([name]) => name),
        min_elevation_deg: num(u.mask),
      };
  }
}

/** The rule the editor holds now (the comms_windows uplink's `function`), or null before the
 * page was first opened. */
export function currentRule(): CommsRule | null {
  return ui === null ? null : ruleOf(ui);
}

/** Hand the editor a flight's reported track (the flights page's fused track): the timeline
 * can then be drawn over the current track. */
export function setReportedTrack(track: ReportedTrack | null): void {
  reported = track;
  if (ui === null) return;
  const option = ui.trackKind.options[1];
  if (option) {
    option.disabled = track === null;
    option.textContent =
      track === null
        ? "current: the flight's reported track"
        : `current: the flight's reported track (${track.points.length} points)`;
  }
  if (track === null) ui.trackKind.value = "drift";
  trackLabels(ui);
}

/** The body of POST /api/comms/timeline the editor holds now. */
export function timelineRequest(): Record<string, unknown> | null {
  if (ui === null) return null;
  const u = ui;
  const hours = num(u.spanH);
  const track =
    u.trackKind.value === "points" && reported !== null
      ? {
          kind: "points",
          epoch_utc: reported.epochUtc,
          points: reported.points,
          speed_mps: num(u.speed),
          toward_deg: num(u.toward),
        }
      : {
          kind: "drift",
          lat_deg: num(u.lat),
          lon_deg: num(u.lon),
          alt_m: num(u.alt),
          speed_mps: num(u.speed),
          toward_deg: num(u.toward),
        };
  return {
    function: ruleOf(u),
    track,
    start_utc: u.start.value.trim(),
    duration_s: typeof hours === "number" ? hours * 3600 : hours,
    margin: num(u.margin),
  };
}

// ---- errors ------------------------------------------------------------------------------

function clearErrors(u: Ui): void {
  u.error.hidden = true;
  u.error.textContent = "";
  for (const e of u.section.querySelectorAll(".comms-field-error")) e.remove();
  for (const e of u.section.querySelectorAll(".comms-invalid")) e.classList.remove("comms-invalid");
}

/** The element a server error's field path names: the longest path of an input it starts
 * with (a field of a rule's window, the orbiters, the track). */
function fieldFor(u: Ui, path: string): HTMLElement | null {
  let best: HTMLElement | null = null;
  let bestLength = -1;
  for (const e of u.section.querySelectorAll<HTMLElement>("[data-path]")) {
    const p = e.dataset["path"] ?? "";
    const matches = path === p || path.startsWith(`${p}.`);
    if (matches && p.length > bestLength && !e.closest("[hidden]")) {
      best = e;
      bestLength = p.length;
    }
  }
  return best;
}

function showErrors(u: Ui, message: string, server: boolean): void {
  u.error.textContent = message;
  u.error.hidden = false;
  if (!server) return;
  // "field.path: what is wrong; other.path: ..." (the server's wording): each problem beside
  // its field too. The periodic rule's fields are function.periodic.*; the server's own
  // checks name function.<field> (function.period_s, function.orbiters.1).
  const body = message.replace(/ \(\d{3}[^)]*\)$/, "").replace(/^\/api\/comms\/timeline: /, "");
  for (const problem of body.split("; ")) {
    const m = /^([A-Za-z0-9_.]+): (.+)$/.exec(problem);
    if (!m || m[1] === undefined || m[2] === undefined) continue;
    let path = m[1];
    if (/^function\.[a-z_]+$/.test(path) || /^function\.orbiters\.\d+$/.test(path)) {
      path = path.replace(/^function\./, `function.${chosenRule(u)}.`);
    }
    const target = fieldFor(u, path);
    if (target === null) continue;
    target.classList.add("comms-invalid");
    const note = el("span", { class: "comms-field-error", "data-testid": "comms-field-error" });
    note.textContent = m[2];
    target.insertAdjacentElement("afterend", note);
  }
}

// ---- the timeline -------------------------------------------------------------------------

function niceStep(spanS: number): number {
  for (const h of [0.25, 0.5, 1, 2, 3, 6, 12, 24]) if (spanS / (h * 3600) <= 12) return h * 3600;
  return 86400;
}

function windowTitle(w: CommsWindowInfo): string {
  const parts = [
    `${w.source}: ${isoShort(w.aos_utc)} to ${isoShort(w.los_utc)} (${minutes(w.duration_s)})`,
    `${formatBytes(w.predicted_bytes)} predicted (${w.predicted_bytes} bytes), ` +
      `${formatBytes(w.plannable_bytes)} to plan, ${formatBytes(w.held_back_bytes)} held back`,
  ];
  if (w.max_elevation_deg !== null) {
    const range = w.range_km === null ? "" : `, range ${w.range_km.toFixed(0)} km there`;
    parts.push(`max elevation ${w.max_elevation_deg.toFixed(1)}°${range}`);
  }
  parts.push(
    `rate ${w.rate_kbps.min}–${w.rate_kbps.max} kbit/s, mean ${w.rate_kbps.mean.toFixed(1)}`,
  );
  if (!w.flown) parts.push("predicted at 0 bytes: not flown");
  return parts.join("\n");
}

function drawTimeline(box: HTMLElement, t: CommsTimeline): void {
  const width = 1100;
  const labelW = 70;
  const rowH = 30;
  const top = 8;
  const axisH = 34;
  const height = top + rowH * t.sources.length + axisH;
  const t0 = utcMs(t.start_utc);
  const t1 = utcMs(t.end_utc);
  const plotW = width - labelW - 12;
  const x = (ms: number): number => labelW + ((ms - t0) / (t1 - t0)) * plotW;
  const root = svg("svg", {
    class: "comms-timeline",
    "data-testid": "comms-timeline",
    "data-windows": t.windows.length,
    viewBox: `0 0 ${width} ${height}`,
    width: "100%",
    role: "img",
    "aria-label": "The comms windows against time",
  });
  t.sources.forEach((source, k) => {
    const y = top + k * rowH;
    root.append(
      svg("rect", { x: labelW, y, width: plotW, height: rowH - 4, fill: "#f5f7f9", rx: 3 }),
    );
    const label = svg("text", { x: labelW - 8, y: y + rowH / 2 + 2, "text-anchor": "end" });
    label.textContent = source;
    label.setAttribute("class", "comms-row-label");
    root.append(label);
  });
  // The time axis: ticks at whole steps of UTC.
  const step = niceStep((t1 - t0) / 1000) * 1000;
  const axisY = top + rowH * t.sources.length + 2;
  root.append(
    svg("line", { x1: labelW, x2: labelW + plotW, y1: axisY, y2: axisY, stroke: "#90a4ae" }),
  );
  for (let ms = Math.ceil(t0 / step) * step; ms <= t1; ms += step) {
    const tx = x(ms);
    root.append(svg("line", { x1: tx, x2: tx, y1: top, y2: axisY + 5, stroke: "#cfd8dc" }));
    const tick = svg("text", { x: tx, y: axisY + 18, "text-anchor": "middle" });
    const iso = new Date(ms).toISOString();
    tick.textContent =
      step >= 86400000 ? iso.slice(5, 10) : `${iso.slice(5, 10)} ${iso.slice(11, 16)}`;
    tick.setAttribute("class", "comms-tick");
    root.append(tick);
  }
  for (const w of t.windows) {
    const k = Math.max(0, t.sources.indexOf(w.source));
    const y = top + k * rowH + 3;
    const a = x(utcMs(w.aos_utc));
    const bw = Math.max(2, x(utcMs(w.los_utc)) - a);
    const g = svg("g", {
      class: "comms-bar",
      "data-testid": "comms-window",
      "data-source": w.source,
      "data-aos": w.aos_utc,
      "data-los": w.los_utc,
      "data-bytes": w.predicted_bytes,
    });
    const colour = SOURCE_COLOURS[w.source] ?? "#455a64";
    g.append(
      svg("rect", {
        x: a,
        y,
        width: bw,
        height: rowH - 10,
        fill: w.flown ? colour : "#b0bec5",
        rx: 2,
      }),
    );
    const title = svg("title", {});
    title.textContent = windowTitle(w);
    g.append(title);
    const text = formatBytes(w.predicted_bytes);
    if (bw > text.length * 7 + 6) {
      const label = svg("text", { x: a + bw / 2, y: y + rowH / 2, "text-anchor": "middle" });
      label.setAttribute("class", "comms-bar-label");
      label.textContent = text;
      g.append(label);
    }
    root.append(g);
  }
  box.replaceChildren(root);
}

function cells(row: HTMLTableRowElement, values: string[], tag: "td" | "th" = "td"): void {
  for (const v of values) row.append(el(tag, {}, v));
}

function drawTable(table: HTMLTableElement, t: CommsTimeline): void {
  table.replaceChildren();
  const head = el("thead");
  const hr = el("tr");
  cells(
    hr,
    [
      "#",
      "source",
      "AOS (UTC)",
      "LOS (UTC)",
      "duration",
      "max elevation",
      "range",
      "rate, kbit/s (min–max, mean)",
      "predicted",
      "to plan",
      `held back (${(t.margin * 100).toFixed(0)} %)`,
    ],
    "th",
  );
  head.append(hr);
  table.append(head);
  const body = el("tbody");
  t.windows.slice(0, TABLE_ROWS).forEach((w, k) => {
    const r = el("tr", { "data-testid": "comms-row" });
    if (!w.flown) r.classList.add("comms-not-flown");
    cells(r, [
      String(k + 1),
      w.source,
      isoShort(w.aos_utc),
      isoShort(w.los_utc),
      minutes(w.duration_s),
      w.max_elevation_deg === null ? "–" : `${w.max_elevation_deg.toFixed(1)}°`,
      w.range_km === null ? "–" : `${w.range_km.toFixed(0)} km`,
      `${w.rate_kbps.min}–${w.rate_kbps.max}, ${w.rate_kbps.mean.toFixed(1)}`,
      formatBytes(w.predicted_bytes),
      formatBytes(w.plannable_bytes),
      formatBytes(w.held_back_bytes),
    ]);
    body.append(r);
  });
  table.append(body);
  const foot = el("tfoot");
  const tt = t.totals;
  const fr = el("tr", {
    "data-testid": "comms-totals",
    "data-windows": String(tt.windows),
    "data-predicted": String(tt.predicted_bytes),
    "data-plannable": String(tt.plannable_bytes),
    "data-held-back": String(tt.held_back_bytes),
  });
  const more = t.windows.length > TABLE_ROWS ? ` (the first ${TABLE_ROWS} listed)` : "";
  cells(fr, [
    "",
    `${tt.windows} windows${more}`,
    `${tt.flown} flown`,
    "",
    minutes(tt.contact_s),
    "",
    "",
    "",
    formatBytes(tt.predicted_bytes),
    formatBytes(tt.plannable_bytes),
    formatBytes(tt.held_back_bytes),
  ]);
  foot.append(fr);
  table.append(foot);
}

async function showTimeline(): Promise<void> {
  if (ui === null) return;
  const u = ui;
  const body = timelineRequest();
  clearErrors(u);
  u.status.textContent = "Computing the windows…";
  u.show.disabled = true;
  const mine = ++generation;
  try {
    const t = await postJson<CommsTimeline>("/api/comms/timeline", body);
    if (mine !== generation) return;
    drawTimeline(u.timeline, t);
    drawTable(u.table, t);
    const tt = t.totals;
    u.status.textContent =
      `${tt.windows} windows from ${isoShort(t.start_utc)} to ${isoShort(t.end_utc)}: ` +
      `${formatBytes(tt.predicted_bytes)} predicted, ${formatBytes(tt.plannable_bytes)} to ` +
      `plan after the ${(t.margin * 100).toFixed(0)} % margin.`;
  } catch (err) {
    if (mine !== generation) return;
    u.status.textContent =
      u.timeline.childElementCount > 0
        ? "The timeline below is still the last rule shown, not the one in the editor."
        : "";
    const message = err instanceof Error ? err.message : String(err);
    showErrors(u, message, err instanceof ApiError && err.status === 400);
  } finally {
    if (mine === generation) u.show.disabled = false;
  }
}

// ---- sending it up ----------------------------------------------------------------------------

/** Send a rule up to a flight as a comms_windows uplink (the flights page's hook): to
 * `flightId`, or to the fragment's `flight=<id>`, or to the running flight; waits for the
 * gondola's ack. Returns what happened, in words. */
export async function sendUp(
  rule: CommsRule | null = currentRule(),
  flightId?: string,
): Promise<string> {
  if (rule === null) return "There is no rule to send: open the comms page first.";
  let given = flightId ?? params.get("flight") ?? null;
  try {
    given = given === null ? null : decodeURIComponent(given);
  } catch {
    // Not encoded: the id as it is.
  }
  const id = await runningFlight(given);
  if (id === null) return "No flight is running: start one on the Flights page, then send.";
  try {
    return uplinkText(await sendUplink({ kind: "comms_windows", function: rule }, id));
  } catch (err) {
    if (err instanceof ApiError && err.status === 404) {
      return `No flight running as '${id}': ${err.message}`;
    }
    throw err;
  }
}

async function sendFromButton(): Promise<void> {
  if (ui === null) return;
  const u = ui;
  clearErrors(u);
  u.send.disabled = true;
  u.sendStatus.textContent = "Sending…";
  try {
    u.sendStatus.textContent = await sendUp();
  } catch (err) {
    u.sendStatus.textContent = "";
    const message = err instanceof Error ? err.message : String(err);
    showErrors(u, message, err instanceof ApiError && err.status === 400);
  } finally {
    u.send.disabled = false;
  }
}

// ---- the page ----------------------------------------------------------------------------------

PAGES.set("comms", {
  title: "Comms windows",
  async open(section: HTMLElement, fragment: Map<string, string>): Promise<void> {
    params = fragment;
    if (ui !== null && ui.section === section) return;
    const u = build(section);
    ui = u;
    u.status.textContent = "Loading the default scenario and the orbiters…";
    const [defaults, orbiters] = await Promise.allSettled([
      getJson<Defaults>("/api/comms/defaults"),
      getJson<{ orbiters: OrbiterInfo[] }>("/api/comms/orbiters"),
    ]);
    const problems: string[] = [];
    if (defaults.status === "rejected")
      problems.push(String(defaults.reason?.message ?? defaults.reason));
    if (orbiters.status === "rejected")
      problems.push(String(orbiters.reason?.message ?? orbiters.reason));
    fill(
      u,
      defaults.status === "fulfilled" ? defaults.value : null,
      orbiters.status === "fulfilled" ? orbiters.value.orbiters : [],
    );
    setReportedTrack(reported);
    u.status.textContent =
      defaults.status === "fulfilled" ? `Filled from the scenario ${defaults.value.scenario}.` : "";
    if (problems.length) showErrors(u, problems.join("; "), false);
  },
});
