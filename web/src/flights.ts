// The flights page (#flights): the mode (a simulated flight queued from a scenario, or a
// gondola connected at an address), the flights with their pause, resume and stop, and the
// flight watched live: its tracks on the map, its latest frame, its acks. The server checks
// a flight's scenario with the scenario model (src/ilp/ground/shell/flights.py); the page
// shows each bad field it names beside the form.

import { el, svg } from "./dom";
import type { RunInfo, RunSummary } from "./api";
import { ApiError, getJson, postJson } from "./api";
import { Flight } from "./flight";
import type { LibraryItem, LibraryKind } from "./library";
import { listLibrary } from "./library";
import { FlightMap } from "./map";
import type { Envelope, FrameAcquired, PoseRelative, Shown } from "./messages";
import { isShown } from "./messages";
import { PAGES } from "./pages";
import { Plots } from "./plots";
import { drawTrackedPoints } from "./points";

interface ScenarioInfo {
  name: string;
  title?: string;
  description?: string;
  environment?: string;
  frames?: number | null;
  duration_s?: number | null;
  seed?: number;
  problem?: string;
}

interface CommandInfo {
  command_id: number;
  kind: string;
  accepted: boolean | null;
  reason: string | null;
}

export interface FlightInfo {
  id: string;
  mode: "simulation" | "hardware";
  label: string;
  state: string;
  created_utc: string;
  run_id: string | null;
  address: string | null;
  frames: number;
  frames_planned: number | null;
  t_s: number;
  error: string | null;
  commands: CommandInfo[];
}

/** The flights the shell has, newest first. */
export async function listFlights(): Promise<FlightInfo[]> {
  return (await getJson<{ flights: FlightInfo[] }>("/api/flights")).flights;
}

const OVER = new Set(["done", "failed", "cancelled", "disconnected"]);

function field(label: string, input: HTMLElement, hint?: string): HTMLLabelElement {
  const l = el("label", { class: "form-field" });
  l.append(el("span", { class: "form-label" }, label), input);
  if (hint) l.append(el("span", { class: "hint" }, hint));
  return l;
}

/** The columns of a live flight's trajectory, as the page builds it from the messages (a
 * finished run's trajectory.csv has these and more). */
const LIVE_COLUMNS = [
  "frame",
  "t_s",
  "true_x_m",
  "true_y_m",
  "true_alt_m",
  "altimeter_range_m",
  "cycle_s",
] as const;

type LiveRow = (number | null)[];

/** A flight watched live: its messages over the live socket, drawn as a run's are (the
 * tracks on the map, the latest frame, the plots) from a trajectory the page builds as the
 * frames and the simulator's truth arrive. */
class LiveView {
  private socket: WebSocket | null = null;
  private run: RunInfo | null = null;
  private history: Shown[] = [];
  private rows = new Map<number, LiveRow>();
  private flight: Flight | null = null;
  private map: FlightMap | null = null;
  private plots: Plots | null = null;
  private fitted = false;
  private readonly root: HTMLElement;
  private readonly title: HTMLElement;
  private readonly status: HTMLElement;
  private readonly mapBox: HTMLElement;
  private readonly plotBoxes: Record<
    "altitude" | "cycle" | "richness" | "store" | "passes",
    HTMLElement
  >;
  private readonly thumb: HTMLImageElement;
  private readonly points: SVGSVGElement;
  /** The latest frame shown: its number and size, for its tracked points. */
  private shown: FrameAcquired | null = null;
  private readonly frameInfo: HTMLElement;
  private readonly acks: HTMLUListElement;
  watching: string | null = null;

  constructor(parent: HTMLElement) {
    this.root = el("section", { class: "panel live", "data-testid": "live-panel" });
    this.root.hidden = true;
    this.title = el("h3", { "data-testid": "live-title" });
    this.status = el("p", { class: "hint", "data-testid": "live-status" });
    const body = el("div", { class: "live-body" });
    this.mapBox = el("div", { class: "map live-map", "data-testid": "live-map" });
    const side = el("div", { class: "live-side" });
    this.thumb = el("img", { "data-testid": "live-thumbnail", alt: "The latest frame" });
    this.thumb.hidden = true;
    this.points = svg("svg");
    this.points.setAttribute("class", "thumb-points");
    this.points.setAttribute("data-testid", "live-tracked-points");
    const wrap = el("span", { class: "thumb-wrap live-thumb" });
    wrap.append(this.thumb, this.points);
    this.frameInfo = el("p", { class: "frame-info", "data-testid": "live-frame-info" });
    this.acks = el("ul", { class: "acks", "data-testid": "live-acks" });
    side.append(wrap, this.frameInfo, el("h4", {}, "Commands and their acks"), this.acks);
    body.append(this.mapBox, side);
    const plots = el("div", { class: "live-plots" });
    const box = (title: string): HTMLElement => {
      const panel = el("section", { class: "panel plot-panel" });
      const plot = el("div", { class: "plot" });
      panel.append(el("h4", {}, title), plot);
      plots.append(panel);
      return plot;
    };
    this.plotBoxes = {
      altitude: box("Altitude and the altimeter's range"),
      cycle: box("Cycle time and the on-board time budget"),
      richness: box("Richness along the track"),
      store: box("Store occupancy"),
      passes: box("Relay passes and what each delivered"),
    };
    this.root.append(this.title, this.status, body, plots);
    parent.append(this.root);
  }

  watch(info: FlightInfo): void {
    if (this.watching === info.id) return;
    this.stop();
    this.watching = info.id;
    this.root.hidden = false;
    this.title.textContent = `Live: ${info.label} (${info.id})`;
    this.status.textContent = "Connecting to the flight's feed…";
    this.acks.replaceChildren();
    this.thumb.hidden = true;
    this.frameInfo.textContent = "No frame yet.";
    this.run = {
      id: info.id,
      name: info.label,
      environment: null,
      frames: info.frames_planned,
      created_utc: info.created_utc,
      start_utc: null,
      duration_s: null,
      distance_m: null,
      has_record: true,
      products_level: null,
    };
    this.history = [];
    this.rows = new Map();
    this.map ??= new FlightMap(this.mapBox, () => undefined, { demExtents: true });
    this.plots ??= new Plots(this.plotBoxes);
    this.fitted = false;
    this.rebuild();
    if (this.flight) this.map.show(this.flight);
    const url = new URL(`api/flights/${encodeURIComponent(info.id)}/live`, location.href);
    url.protocol = url.protocol === "https:" ? "wss:" : "ws:";
    const socket = new WebSocket(url);
    this.socket = socket;
    socket.onmessage = (ev: MessageEvent<string>) => this.receive(info.id, ev.data);
    socket.onclose = () => {
      if (this.socket === socket) this.status.textContent += " (feed closed)";
    };
  }

  /** A frame's row, made when its first message comes. */
  private row(frame: number): LiveRow {
    let r = this.rows.get(frame);
    if (r === undefined) {
      r = LIVE_COLUMNS.map(() => null);
      r[0] = frame;
      this.rows.set(frame, r);
    }
    return r;
  }

  private receive(id: string, data: string): void {
    if (this.watching !== id) return;
    const m = JSON.parse(data) as Envelope & Record<string, unknown>;
    if (m.kind === "end_of_flight") {
      const error = typeof m["error"] === "string" ? `: ${m["error"]}` : "";
      this.status.textContent = `The flight is over (${String(m["state"])})${error}.`;
      return;
    }
    if (m.kind === "truth_pose") {
      const p = (m["pose"] as { p_cam_in_world_m: [number, number, number] }).p_cam_in_world_m;
      const r = this.row(Number(m["frame"]));
      [r[1], r[2], r[3], r[4]] = [m.t_s, p[0], p[1], p[2]];
    } else if (m.kind === "ack") {
      const li = el("li", { "data-testid": "live-ack" });
      const ok = m["accepted"] === true;
      li.textContent = `${String(m["command_kind"])} #${String(m["command_id"])}: ${
        ok ? "accepted" : `refused (${String(m["reason"])})`
      }`;
      li.classList.add(ok ? "ack-ok" : "ack-refused");
      this.acks.prepend(li);
    } else if (isShown(m as Envelope)) {
      this.history.push(m as unknown as Shown);
      if (m.kind === "pose_relative") {
        const p = m as unknown as PoseRelative;
        if (this.shown !== null && p.frame === this.shown.frame) {
          drawTrackedPoints(
            this.points,
            p.tracked_px,
            this.shown.image_cols,
            this.shown.image_rows,
          );
        }
      }
      if (m.kind === "frame_acquired") {
        const f = m as unknown as FrameAcquired;
        const r = this.row(f.frame);
        [r[1], r[5], r[6]] = [f.t_s, f.altimeter_range_m, f.cycle_s];
        this.showFrame(id, f);
      }
    }
    const frames = this.rows.size;
    this.status.textContent = `Flight time ${m.t_s.toFixed(0)} s · ${frames} frames`;
    this.draw();
  }

  /** The Flight the views draw: the messages so far, and the trajectory of the frames whose
   * time is known. */
  private rebuild(): void {
    if (this.run === null) return;
    const rows = [...this.rows.values()]
      .filter((r) => r[1] !== null && r[2] !== null)
      .sort((a, b) => (a[0] as number) - (b[0] as number));
    const table = { columns: [...LIVE_COLUMNS], rows };
    const last = rows[rows.length - 1];
    const summary = {
      frames: rows.length,
      duration_s: last ? (last[1] as number) : 0,
    } as RunSummary;
    this.flight = new Flight(this.run, summary, table, [], this.history);
  }

  private drawQueued = false;

  private draw(): void {
    if (this.drawQueued) return;
    this.drawQueued = true;
    requestAnimationFrame(() => {
      this.drawQueued = false;
      this.rebuild();
      if (this.flight === null || this.map === null || this.plots === null) return;
      if (!this.fitted && this.flight.trueTrack().length >= 2) {
        this.fitted = true;
        this.map.show(this.flight);
      } else {
        this.map.update(this.flight);
      }
      this.plots.update(this.flight);
    });
  }

  private showFrame(id: string, m: FrameAcquired): void {
    this.shown = m;
    drawTrackedPoints(this.points, undefined, 0, 0);
    this.thumb.src = `api/flights/${encodeURIComponent(id)}/frames/${m.frame}/thumbnail`;
    this.thumb.hidden = false;
    const h = Number.isFinite(m.height_m) ? `${m.height_m.toFixed(2)} m` : "–";
    this.frameInfo.textContent = `Frame ${m.frame} at t = ${m.t_s.toFixed(1)} s, height ${h}`;
  }

  stop(): void {
    this.socket?.close();
    this.socket = null;
    this.watching = null;
  }
}

class FlightsPage {
  readonly title = "Flights";
  private section: HTMLElement | null = null;
  private list!: HTMLTableSectionElement;
  private errors!: HTMLUListElement;
  private hwError!: HTMLElement;
  private scenario!: HTMLSelectElement;
  private seed!: HTMLInputElement;
  private frames!: HTMLInputElement;
  private overrides!: HTMLTextAreaElement;
  /** The library's models to fly with, one picker each. */
  private pickers: { kind: LibraryKind; role: string | null; select: HTMLSelectElement }[] = [];
  private live!: LiveView;
  private timer: number | null = null;
  private flights: FlightInfo[] = [];

  async open(section: HTMLElement, params: Map<string, string>): Promise<void> {
    if (this.section === null) this.build(section);
    await Promise.all([this.loadScenarios(), this.loadModels()]);
    await this.refresh();
    const watch = params.get("flight");
    const target =
      this.flights.find((f) => f.id === watch) ?? this.flights.find((f) => !OVER.has(f.state));
    if (target) this.live.watch(target);
    this.timer ??= window.setInterval(() => void this.refresh(), 1000);
  }

  close(): void {
    if (this.timer !== null) window.clearInterval(this.timer);
    this.timer = null;
    this.live.stop();
  }

  private build(section: HTMLElement): void {
    this.section = section;
    section.append(el("h2", {}, "Flights"));
    const forms = el("div", { class: "flight-forms" });

    // Simulation
    const sim = el("form", { class: "panel flight-form", "data-testid": "flight-form" });
    sim.append(el("h3", {}, "Simulation: queue a flight"));
    this.scenario = el("select", { "data-testid": "flight-scenario", name: "scenario" });
    this.seed = el("input", {
      type: "number",
      min: "0",
      step: "1",
      placeholder: "the scenario's",
      "data-testid": "flight-seed",
    });
    this.frames = el("input", {
      type: "number",
      min: "1",
      step: "1",
      placeholder: "the scenario's",
      "data-testid": "flight-frames",
    });
    this.overrides = el("textarea", {
      rows: "3",
      spellcheck: "false",
      placeholder: "camera.width=256\nwind.speed_mps=12",
      "data-testid": "flight-overrides",
    });
    const pick = (kind: LibraryKind, role: string | null, testid: string): HTMLSelectElement => {
      const select = el("select", { "data-testid": testid });
      this.pickers.push({ kind, role, select });
      return select;
    };
    this.errors = el("ul", { class: "form-errors", "data-testid": "flight-errors" });
    const submit = el("button", { type: "submit", "data-testid": "flight-queue" }, "Queue flight");
    sim.append(
      field("Scenario", this.scenario),
      field("Seed", this.seed),
      field("Frames", this.frames),
      field("Overrides", this.overrides, "One key.sub=value a line (values as YAML)."),
      field("Camera model", pick("camera", null, "flight-camera"), "From the model library."),
      field(
        "Terrain",
        pick("terrain", "terrain", "flight-terrain"),
        "From the model library: the world flown over.",
      ),
      field(
        "Orbital reference DEM",
        pick("terrain", "mola", "flight-reference"),
        "From the model library: the MOLA-like DEM the absolute fixes match.",
      ),
      field("Balloon antenna", pick("antenna", "site", "flight-antenna"), "Its gain table."),
      field(
        "Orbiter",
        pick("orbiter", null, "flight-orbiter"),
        "Its elements: the relay passes are predicted for it alone.",
      ),
      submit,
      this.errors,
    );
    sim.addEventListener("submit", (ev) => {
      ev.preventDefault();
      void this.queue();
    });

    // Hardware
    const hw = el("form", { class: "panel flight-form", "data-testid": "hardware-form" });
    hw.append(el("h3", {}, "Hardware: connect to a gondola"));
    const address = el("input", {
      placeholder: "127.0.0.1:8766",
      "data-testid": "hardware-address",
      autocomplete: "off",
    });
    const token = el("input", {
      type: "password",
      "data-testid": "hardware-token",
      autocomplete: "off",
    });
    this.hwError = el("p", { class: "form-error", "data-testid": "hardware-error" });
    hw.append(
      field("Address", address, "host:port of the gondola's link."),
      field("Link token", token),
      el("button", { type: "submit", "data-testid": "hardware-connect" }, "Connect"),
      this.hwError,
    );
    hw.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.hwError.textContent = "";
      postJson<FlightInfo>("/api/flights/connect", { address: address.value, token: token.value })
        .then(async (f) => {
          await this.refresh();
          this.live.watch(f);
        })
        .catch((err: unknown) => {
          this.hwError.textContent = err instanceof Error ? err.message : String(err);
        });
    });
    forms.append(sim, hw);
    section.append(forms);

    const table = el("table", { class: "flights-table", "data-testid": "flights-list" });
    const head = el("thead");
    const hr = el("tr");
    for (const h of ["Flight", "Mode", "State", "Frames", "Flight time", ""])
      hr.append(el("th", {}, h));
    head.append(hr);
    this.list = el("tbody");
    table.append(head, this.list);
    const listPanel = el("section", { class: "panel" });
    listPanel.append(el("h3", {}, "Flights"), table);
    section.append(listPanel);
    this.live = new LiveView(section);
  }

  private async loadScenarios(): Promise<void> {
    const { scenarios } = await getJson<{ scenarios: ScenarioInfo[] }>("/api/scenarios");
    const chosen = this.scenario.value;
    this.scenario.replaceChildren();
    for (const s of scenarios) {
      const o = el(
        "option",
        { value: s.name },
        s.title ? `${s.name}: ${s.description ?? ""}` : s.name,
      );
      this.scenario.append(o);
    }
    if (chosen) this.scenario.value = chosen;
  }

  private async loadModels(): Promise<void> {
    const fill = (select: HTMLSelectElement, items: LibraryItem[], none: string): void => {
      const chosen = select.value;
      select.replaceChildren(el("option", { value: "" }, none));
      for (const item of items) select.append(el("option", { value: item.id }, item.label));
      if (items.some((i) => i.id === chosen)) select.value = chosen;
    };
    const items = await listLibrary();
    for (const p of this.pickers) {
      fill(
        p.select,
        items.filter((i) => i.kind === p.kind),
        "the scenario's",
      );
    }
  }

  private request(): Record<string, unknown> | null {
    this.errors.replaceChildren();
    const overrides: Record<string, unknown> = {};
    const lines = this.overrides.value.split("\n").map((l) => l.trim());
    for (const [i, line] of lines.entries()) {
      if (line === "") continue;
      const eq = line.indexOf("=");
      if (eq <= 0) {
        this.errors.append(el("li", {}, `Overrides, line ${i + 1}: expected key=value`));
        return null;
      }
      const raw = line.slice(eq + 1).trim();
      let value: unknown = raw;
      try {
        value = JSON.parse(raw);
      } catch {
        // Not JSON: the text itself (the server reads it as YAML would a plain string).
      }
      overrides[line.slice(0, eq).trim()] = value;
    }
    const body: Record<string, unknown> = { scenario: this.scenario.value, overrides };
    if (this.seed.value !== "") body["seed"] = Number(this.seed.value);
    if (this.frames.value !== "") body["frames"] = Number(this.frames.value);
    const models: { id: string; role?: string }[] = [];
    for (const p of this.pickers) {
      if (p.select.value) models.push({ id: p.select.value, ...(p.role ? { role: p.role } : {}) });
    }
    if (models.length) body["models"] = models;
    return body;
  }

  private async queue(): Promise<void> {
    const body = this.request();
    if (body === null) return;
    const response = await fetch("/api/flights", {
      method: "POST",
      headers: { Accept: "application/json", "Content-Type": "application/json" },
      body: JSON.stringify(body),
    });
    const answer = (await response.json().catch(() => ({}))) as Record<string, unknown>;
    if (!response.ok) {
      const fields = answer["fields"] as { field: string; message: string }[] | undefined;
      if (fields && fields.length) {
        for (const f of fields) {
          this.errors.append(el("li", { "data-field": f.field }, `${f.field}: ${f.message}`));
        }
      } else {
        const text =
          typeof answer["error"] === "string" ? answer["error"] : `HTTP ${response.status}`;
        this.errors.append(el("li", {}, text));
      }
      return;
    }
    const f = answer as unknown as FlightInfo;
    await this.refresh();
    this.live.watch(f);
  }

  private async refresh(): Promise<void> {
    try {
      this.flights = await listFlights();
    } catch (err) {
      if (err instanceof ApiError) return;
      throw err;
    }
    this.list.replaceChildren();
    if (this.flights.length === 0) {
      const tr = el("tr");
      tr.append(el("td", { colspan: "6", class: "hint" }, "No flight yet: queue one above."));
      this.list.append(tr);
    }
    for (const f of this.flights) this.list.append(this.row(f));
  }

  private row(f: FlightInfo): HTMLTableRowElement {
    const tr = el("tr", { "data-testid": "flight-row", "data-id": f.id, "data-state": f.state });
    tr.append(
      el("td", {}, `${f.label} (${f.id})`),
      el("td", {}, f.mode),
      el("td", { "data-testid": "flight-state" }, f.error ? `${f.state}: ${f.error}` : f.state),
      el(
        "td",
        { "data-testid": "flight-frames-done" },
        `${f.frames}${f.frames_planned ? ` / ${f.frames_planned}` : ""}`,
      ),
      el("td", {}, `${f.t_s.toFixed(0)} s`),
    );
    const actions = el("td", { class: "flight-actions" });
    const button = (label: string, action: string, enabled: boolean): void => {
      const b = el("button", { type: "button", "data-testid": `flight-${action}` }, label);
      b.disabled = !enabled;
      b.addEventListener("click", () => {
        postJson(`/api/flights/${encodeURIComponent(f.id)}/${action}`, {})
          .then(() => this.refresh())
          .catch((err: unknown) => {
            this.errors.replaceChildren(
              el("li", {}, err instanceof Error ? err.message : String(err)),
            );
          });
      });
      actions.append(b);
    };
    const live = !OVER.has(f.state);
    button("Pause", "pause", f.state === "running");
    button(
      "Resume",
      "resume",
      f.state === "paused" || (f.mode === "hardware" && f.state === "running"),
    );
    button("Stop", "stop", live && f.state !== "finishing");
    const watch = el("button", { type: "button", "data-testid": "flight-watch" }, "Watch");
    watch.addEventListener("click", () => this.live.watch(f));
    actions.append(watch);
    if (f.run_id && f.state === "done") {
      const a = el(
        "a",
        { href: `#run=${encodeURIComponent(f.run_id)}`, "data-testid": "flight-open-run" },
        "Open the run",
      );
      actions.append(a);
    }
    tr.append(actions);
    return tr;
  }
}

PAGES.set("flights", new FlightsPage());
