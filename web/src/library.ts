// The model library page (#library): an upload form per kind (camera models, antenna tables,
// terrain, orbiter elements), each showing the server's refusal next to it, and the items the
// library holds with what each file says, a download, a delete and, for terrain, its hillshade
// and where it lies on Mars. The server checks every upload with the CLI's readers
// (docs/shell.md, "Model library"); the page only shows what it answers.

import { el, svg } from "./dom";
import { ApiError, errorText, getJson } from "./api";
import { PAGES } from "./pages";
import { formatBytes } from "./plots";
import { runningFlight, sendUplink, uplinkText } from "./uplink";

export type LibraryKind = "camera" | "antenna" | "terrain" | "orbiter";

/** The kinds in the page's order. */
export const LIBRARY_KINDS: readonly LibraryKind[] = ["camera", "antenna", "terrain", "orbiter"];

/** A library item as GET /api/library lists it; `summary` depends on the kind. */
export interface LibraryItem {
  id: string;
  kind: LibraryKind;
  /** The file name it was uploaded as (a label only). */
  label: string;
  /** The name the server keeps it under. */
  file_name: string;
  size_bytes: number;
  sha256: string;
  uploaded_utc: string;
  has_preview: boolean;
  summary: Record<string, unknown>;
}

interface TerrainBounds {
  lat_min: number;
  lat_max: number;
  lon_min: number;
  lon_max: number;
}

/** The library's items, newest first; of one kind when given (for the flights page's pickers). */
export async function listLibrary(kind?: LibraryKind): Promise<LibraryItem[]> {
  const query = kind === undefined ? "" : `?${new URLSearchParams({ kind })}`;
  return (await getJson<{ items: LibraryItem[] }>(`/api/library${query}`)).items;
}

function itemPath(id: string): string {
  return `/api/library/${encodeURIComponent(id)}`;
}

/** The URL of an item's file, as uploaded. */
export function libraryFileUrl(id: string): string {
  return `${itemPath(id)}/file`;
}

/** The URL of a terrain item's hillshade PNG. */
export function libraryPreviewUrl(id: string): string {
  return `${itemPath(id)}/preview.png`;
}

async function send(method: string, path: string, body?: Blob): Promise<unknown> {
  let response: Response;
  try {
    response = await fetch(path, {
      method,
      body: body ?? null,
      headers: { Accept: "application/json" },
    });
  } catch (err) {
    throw new ApiError(`the shell server cannot be reached (${String(err)})`, 0);
  }
  if (!response.ok) throw new ApiError(await errorText(response), response.status);
  return response.json();
}

/** Upload a file to the library: its bytes as the body, its name as a label. */
export async function uploadToLibrary(kind: LibraryKind, file: File): Promise<LibraryItem> {
  const query = new URLSearchParams({ name: file.name });
  return (await send("POST", `/api/library/${kind}?${query}`, file)) as LibraryItem;
}

export async function deleteLibraryItem(id: string): Promise<void> {
  await send("DELETE", itemPath(id));
}

// ---- the page --------------------------------------------------------------------------

interface KindSpec {
  title: string;
  accept: string;
  hint: string;
}

const KINDS: Record<LibraryKind, KindSpec> = {
  camera: {
    title: "Camera model",
    accept: ".yaml,.yml",
    hint: "ROS camera_info or OpenCV FileStorage YAML, at most 64 KiB.",
  },
  antenna: {
    title: "Antenna table",
    accept: ".yaml,.yml",
    hint: "YAML: name, off_boresight_deg, gain_dbi; at most 256 KiB.",
  },
  terrain: {
    title: "Terrain",
    accept: ".tif,.tiff,.img",
    hint:
      "A GeoTIFF, or a PDS3 image with its label attached (.img): one band of heights in a " +
      "Mars CRS, at most 256 MiB. PDS3 detached labels and PDS4 products are two files: " +
      "convert them to a GeoTIFF first (gdal_translate).",
  },
  orbiter: {
    title: "Orbiter elements",
    accept: ".yaml,.yml",
    hint: "YAML: name, epoch and the six Keplerian elements; at most 256 KiB.",
  },
};

function num(v: unknown): number | null {
  return typeof v === "number" && Number.isFinite(v) ? v : null;
}

function fixed(v: unknown, digits: number): string {
  const n = num(v);
  return n === null ? "–" : n.toFixed(digits).replace("-", "\u2212");
}

function str(v: unknown): string {
  return typeof v === "string" ? v : "–";
}

/** A latitude or longitude as 4.48° S, 137.32° E. */
function deg(v: unknown, pos: string, neg: string): string {
  const n = num(v);
  if (n === null) return "–";
  return `${Math.abs(n).toFixed(2)}° ${n < 0 ? neg : pos}`;
}

/** What an item's file says, as lines of text. */
export function summaryLines(item: LibraryItem): string[] {
  const s = item.summary;
  switch (item.kind) {
    case "camera": {
      const d = Array.isArray(s.distortion) ? s.distortion.map((k) => fixed(k, 4)) : [];
      const fov = Array.isArray(s.fov_deg) ? s.fov_deg : [];
      return [
        `${str(s.name)}: ${fixed(s.width, 0)} × ${fixed(s.height, 0)} px, ` +
          `${s.format === "opencv" ? "OpenCV YAML" : "ROS camera_info"}`,
        `fx ${fixed(s.fx, 2)}, fy ${fixed(s.fy, 2)}, cx ${fixed(s.cx, 2)}, cy ${fixed(s.cy, 2)} px`,
        `${str(s.distortion_model)} (k1, k2, p1, p2, k3) = (${d.join(", ")})`,
        `field of view ${fixed(fov[0], 1)}° × ${fixed(fov[1], 1)}°`,
      ];
    }
    case "antenna":
      return [
        str(s.name),
        `peak ${fixed(s.peak_gain_dbi, 1)} dBi at ${fixed(s.peak_off_boresight_deg, 0)}° ` +
          `off boresight; lowest ${fixed(s.min_gain_dbi, 1)} dBi`,
        `${fixed(s.points, 0)} points, 0° to ${fixed(s.max_off_boresight_deg, 0)}°`,
      ];
    case "orbiter": {
      const e = (s.elements ?? {}) as Record<string, unknown>;
      return [
        `${str(s.name)}, epoch ${str(s.epoch_utc)}`,
        `a ${fixed(e.semi_major_axis_km, 2)} km, e ${fixed(e.eccentricity, 5)}, ` +
          `i ${fixed(e.inclination_deg, 2)}°`,
        `Ω ${fixed(e.raan_deg, 2)}°, ω ${fixed(e.arg_periapsis_deg, 2)}°, ` +
          `M ${fixed(e.mean_anomaly_deg, 2)}°`,
        `period ${fixed(s.period_min, 1)} min, ${fixed(s.periapsis_altitude_km, 0)} × ` +
          `${fixed(s.apoapsis_altitude_km, 0)} km altitude`,
      ];
    }
    case "terrain": {
      const b = (s.bounds_lat_lon_deg ?? {}) as Partial<TerrainBounds>;
      const c = Array.isArray(s.centre_lat_lon_deg) ? s.centre_lat_lon_deg : [];
      const res = Array.isArray(s.resolution) ? s.resolution : [];
      const resM = Array.isArray(s.resolution_m) ? s.resolution_m : [];
      const h = Array.isArray(s.height_range_m) ? s.height_range_m : [];
      const unit = str(s.resolution_unit);
      const cells =
        unit === "m"
          ? `${fixed(res[0], 2)} × ${fixed(res[1], 2)} m cells`
          : `${fixed(res[0], 5)} × ${fixed(res[1], 5)} ${unit} cells ` +
            `(${fixed(resM[0], 1)} × ${fixed(resM[1], 1)} m)`;
      return [
        `${str(s.format)}, ${str(s.crs_name)}`,
        `${fixed(s.width, 0)} × ${fixed(s.height, 0)} cells, ${cells}`,
        `heights ${fixed(h[0], 1)} to ${fixed(h[1], 1)} m` +
          (num(s.valid_fraction) !== null && (s.valid_fraction as number) < 1
            ? ` (${fixed(100 * (s.valid_fraction as number), 1)} % of cells hold one)`
            : ""),
        `latitude ${deg(b.lat_min, "N", "S")} to ${deg(b.lat_max, "N", "S")}, ` +
          `longitude ${deg(b.lon_min, "E", "W")} to ${deg(b.lon_max, "E", "W")}`,
        `centre ${deg(c[0], "N", "S")}, ${deg(c[1], "E", "W")} (planetocentric, east)`,
      ];
    }
  }
}

/** A plate carrée of Mars (-180..180 east, -90..90) with the terrain's outline on it. */
function marsPlate(item: LibraryItem): SVGElement {
  const plate = svg("svg", {
    viewBox: "-180 -90 360 180",
    class: "library-plate",
    role: "img",
    "data-testid": "library-mars-plate",
  });
  const title = svg("title", {});
  title.textContent = "Where the terrain lies on Mars (latitude and east longitude)";
  plate.append(title, svg("rect", { x: -180, y: -90, width: 360, height: 180, class: "ground" }));
  for (let lon = -120; lon <= 120; lon += 60) {
    plate.append(svg("line", { x1: lon, y1: -90, x2: lon, y2: 90, class: "grid" }));
  }
  for (let lat = -60; lat <= 60; lat += 30) {
    plate.append(svg("line", { x1: -180, y1: -lat, x2: 180, y2: -lat, class: "grid" }));
  }
  plate.append(svg("line", { x1: -180, y1: 0, x2: 180, y2: 0, class: "equator" }));
  const b = item.summary.bounds_lat_lon_deg as TerrainBounds | undefined;
  const c = item.summary.centre_lat_lon_deg as [number, number] | undefined;
  if (b && [b.lat_min, b.lat_max, b.lon_min, b.lon_max].every(Number.isFinite)) {
    const width = b.lon_max - b.lon_min;
    const height = b.lat_max - b.lat_min;
    // A terrain across the 180° meridian is drawn in two parts, each side of the plate.
    for (const shift of b.lon_max > 180 ? [0, -360] : [0]) {
      const rect = svg("rect", {
        x: b.lon_min + shift,
        y: -b.lat_max,
        width: Math.max(width, 0.3),
        height: Math.max(height, 0.3),
        class: "footprint",
        "data-testid": "library-footprint",
        "data-lat-min": b.lat_min,
        "data-lat-max": b.lat_max,
        "data-lon-min": b.lon_min,
        "data-lon-max": b.lon_max,
      });
      plate.append(rect);
    }
    if (c) {
      // A small terrain is a point on a plate of Mars: the ring marks it.
      plate.append(svg("circle", { cx: c[1], cy: -c[0], r: 5, class: "marker" }));
    }
  }
  return plate;
}

class LibraryPage {
  private built = false;
  private readonly errors = new Map<LibraryKind, HTMLElement>();
  private readonly statuses = new Map<LibraryKind, HTMLElement>();
  private list!: HTMLTableSectionElement;
  private count!: HTMLElement;

  build(section: HTMLElement): void {
    if (this.built) return;
    this.built = true;
    section.append(
      el("h2", { class: "page-title" }, "Model library"),
      el(
        "p",
        { class: "hint" },
        "Files for the flights: each upload is checked as the command line checks it, and " +
          "kept under a name of the shell's own. Pick them for a flight on the Flights page.",
      ),
    );
    const forms = el("div", { class: "library-forms" });
    for (const kind of LIBRARY_KINDS) forms.append(this.form(kind));
    section.append(forms);

    const panel = el("section", { class: "panel library-items" });
    this.count = el("h3", {}, "Items");
    const table = el("table", { class: "library-table", "data-testid": "library-list" });
    const head = el("thead");
    const row = el("tr");
    for (const h of ["Kind", "File", "What it holds", "Terrain", ""]) row.append(el("th", {}, h));
    head.append(row);
    this.list = el("tbody");
    table.append(head, this.list);
    panel.append(this.count, table);
    section.append(panel);
  }

  private form(kind: LibraryKind): HTMLElement {
    const spec = KINDS[kind];
    const form = el("form", {
      class: "panel library-form",
      "data-testid": `library-form-${kind}`,
      "data-kind": kind,
    });
    const id = `library-file-${kind}`;
    const input = el("input", {
      type: "file",
      id,
      accept: spec.accept,
      "data-testid": id,
    });
    const button = el(
      "button",
      { type: "submit", class: "library-upload", "data-testid": `library-upload-${kind}` },
      "Upload",
    );
    const error = el("p", {
      class: "library-error",
      role: "alert",
      "data-testid": `library-error-${kind}`,
    });
    error.hidden = true;
    const status = el("p", { class: "hint", "data-testid": `library-status-${kind}` });
    this.errors.set(kind, error);
    this.statuses.set(kind, status);
    const row = el("div", { class: "library-form-row" });
    row.append(input, button);
    form.append(
      el("h3", {}, spec.title),
      el("label", { for: id, class: "hint" }, spec.hint),
      row,
      error,
      status,
    );
    input.addEventListener("change", () => {
      error.hidden = true;
      status.textContent = "";
    });
    form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      void this.upload(kind, input, button);
    });
    return form;
  }

  private async upload(
    kind: LibraryKind,
    input: HTMLInputElement,
    button: HTMLButtonElement,
  ): Promise<void> {
    const error = this.errors.get(kind)!;
    const status = this.statuses.get(kind)!;
    const file = input.files?.[0];
    error.hidden = true;
    if (file === undefined) {
      error.textContent = "Choose a file first.";
      error.hidden = false;
      return;
    }
    button.disabled = true;
    button.dataset.state = "uploading";
    status.textContent = `Uploading ${file.name} (${formatBytes(file.size)})…`;
    try {
      const item = await uploadToLibrary(kind, file);
      status.textContent = `${item.label} is in the library.`;
      input.value = "";
      await this.refresh();
    } catch (err) {
      status.textContent = "";
      error.textContent =
        err instanceof ApiError ? `Refused: ${err.message}` : `The upload failed: ${String(err)}`;
      error.hidden = false;
    } finally {
      button.disabled = false;
      delete button.dataset.state;
    }
  }

  async refresh(): Promise<void> {
    const items = await listLibrary();
    this.count.textContent = `Items (${items.length})`;
    const rows = items.map((item) => this.row(item));
    if (rows.length === 0) {
      const empty = el("tr", { class: "library-empty" });
      empty.append(el("td", { colspan: "5" }, "The library is empty: upload a file above."));
      rows.push(empty);
    }
    this.list.replaceChildren(...rows);
  }

  private row(item: LibraryItem): HTMLTableRowElement {
    const tr = el("tr", {
      "data-testid": "library-item",
      "data-kind": item.kind,
      "data-id": item.id,
    });
    tr.append(el("td", { class: "library-kind" }, KINDS[item.kind].title));

    const file = el("td", { class: "library-file" });
    file.append(
      el("div", { class: "library-label", "data-testid": "library-label" }, item.label),
      el("div", { class: "hint" }, `${formatBytes(item.size_bytes)}, ${item.uploaded_utc}`),
      el("div", { class: "hint mono", title: `SHA-256 ${item.sha256}` }, item.file_name),
    );
    tr.append(file);

    const summary = el("td", { class: "library-summary", "data-testid": "library-summary" });
    for (const line of summaryLines(item)) summary.append(el("div", {}, line));
    tr.append(summary);

    const cell = el("td");
    const terrain = el("div", { class: "library-terrain" });
    cell.append(terrain);
    if (item.kind === "terrain") {
      if (item.has_preview) {
        terrain.append(
          el("img", {
            class: "library-preview",
            src: libraryPreviewUrl(item.id),
            alt: `Hillshade of ${item.label} (sun from the north-west, 45° up)`,
            "data-testid": "library-preview",
          }),
        );
      }
      terrain.append(marsPlate(item));
    }
    tr.append(cell);

    const actions = el("td", { class: "library-actions" });
    const download = el(
      "a",
      {
        href: libraryFileUrl(item.id),
        download: item.file_name,
        "data-testid": "library-download",
      },
      "Download",
    );
    const remove = el(
      "button",
      { type: "button", class: "library-delete", "data-testid": "library-delete" },
      "Delete",
    );
    remove.addEventListener("click", () => {
      if (!window.confirm(`Delete ${item.label} from the library?`)) return;
      remove.disabled = true;
      void deleteLibraryItem(item.id)
        .then(() => this.refresh())
        .finally(() => {
          remove.disabled = false;
        });
    });
    actions.append(download, remove);
    if (item.kind === "camera" || item.kind === "terrain") actions.append(this.sendUpButton(item));
    tr.append(actions);
    return tr;
  }

  /** Send a camera model (camera_model) or a terrain (terrain_reference) up to the running
   * flight, and show the gondola's ack beside the button. */
  private sendUpButton(item: LibraryItem): HTMLElement {
    const box = el("div", { class: "library-send" });
    const button = el(
      "button",
      { type: "button", "data-testid": "library-send-up" },
      "Send up to the running flight",
    );
    const status = el("p", { class: "hint", "data-testid": "library-send-status" });
    button.addEventListener("click", () => {
      button.disabled = true;
      status.textContent = "Sending…";
      const kind = item.kind === "camera" ? "camera_model" : "terrain_reference";
      runningFlight(new URLSearchParams(location.hash.slice(1)).get("flight"))
        .then(async (flightId) => {
          if (flightId === null) {
            status.textContent = "No flight is running: start one on the Flights page.";
            return;
          }
          status.textContent = uplinkText(
            await sendUplink({ kind, library_id: item.id }, flightId),
          );
        })
        .catch((err: unknown) => {
          status.textContent = err instanceof Error ? err.message : String(err);
        })
        .finally(() => {
          button.disabled = false;
        });
    });
    box.append(button, status);
    return box;
  }
}

const page = new LibraryPage();

PAGES.set("library", {
  title: "Model library",
  async open(section: HTMLElement): Promise<void> {
    page.build(section);
    await page.refresh();
  },
});
