// "Received on the ground": what the ground reassembled from the relay passes (the run's
// ground/ folder, GET /api/runs/{id}/received), a row per product (frames' images, poses and
// metadata, DEM tiles) with the quality layers and bytes it holds and when they came; a
// picked frame or DEM tile shown decoded at its first N layers (a slider over the layers
// held), and each product's verified bytes as a download.

import type { ReceivedProduct } from "./api";
import { downloadUrl, getReceived, previewUrl } from "./api";
import { formatBytes } from "./plots";

type Filter = "image" | "dem_tile" | "pose" | "metadata" | "all";

const FILTERS: [Filter, string][] = [
  ["image", "frames"],
  ["dem_tile", "DEM tiles"],
  ["pose", "poses"],
  ["metadata", "metadata"],
  ["all", "everything"],
];

const KIND_LABEL: Record<ReceivedProduct["kind"], string> = {
  image: "frame",
  pose: "pose",
  metadata: "metadata",
  dem_tile: "DEM tile",
  other: "other",
};

function fmtTime(t: number | null): string {
  if (t === null) return "–";
  const h = Math.floor(t / 3600);
  const m = Math.floor((t % 3600) / 60);
  const s = Math.floor(t % 60);
  return `${h}:${String(m).padStart(2, "0")}:${String(s).padStart(2, "0")}`;
}

function el<K extends keyof HTMLElementTagNameMap>(
  tag: K,
  text?: string,
  className?: string,
): HTMLElementTagNameMap[K] {
  const e = document.createElement(tag);
  if (text !== undefined) e.textContent = text;
  if (className) e.className = className;
  return e;
}

/** The panel of one run's received products. */
export class ReceivedPanel {
  private readonly root: HTMLElement;
  private readonly status: HTMLParagraphElement;
  private readonly filter: HTMLSelectElement;
  private readonly table: HTMLTableElement;
  private readonly viewer: HTMLDivElement;
  private readonly image: HTMLImageElement;
  private readonly slider: HTMLInputElement;
  private readonly sliderText: HTMLSpanElement;
  private readonly caption: HTMLParagraphElement;
  private readonly download: HTMLAnchorElement;
  private products: ReceivedProduct[] = [];
  private picked: ReceivedProduct | null = null;
  private run: string | null = null;

  constructor(root: HTMLElement) {
    this.root = root;
    const head = el("div", undefined, "panel-head");
    head.append(el("h3", "Received on the ground"));
    this.filter = el("select");
    this.filter.dataset["testid"] = "received-filter";
    this.filter.setAttribute("aria-label", "Products shown");
    for (const [value, label] of FILTERS) {
      const option = el("option", label);
      option.value = value;
      this.filter.append(option);
    }
    this.filter.addEventListener("change", () => this.drawTable());
    head.append(this.filter);
    this.status = el("p", "", "hint");
    this.status.dataset["testid"] = "received-status";
    const body = el("div", undefined, "received-body");
    const scroll = el("div", undefined, "received-scroll");
    this.table = el("table", undefined, "received-table");
    this.table.dataset["testid"] = "received-table";
    scroll.append(this.table);
    this.viewer = el("div", undefined, "received-viewer");
    this.viewer.dataset["testid"] = "received-viewer";
    this.image = el("img");
    this.image.dataset["testid"] = "received-preview";
    this.image.alt = "The product decoded at the layers chosen";
    const controls = el("label", undefined, "received-layers");
    this.slider = el("input");
    this.slider.type = "range";
    this.slider.min = "1";
    this.slider.step = "1";
    this.slider.dataset["testid"] = "received-layer-slider";
    this.slider.setAttribute("aria-label", "Quality layers decoded");
    this.sliderText = el("span");
    this.sliderText.dataset["testid"] = "received-layer-text";
    controls.append("Layers ", this.slider, this.sliderText);
    this.slider.addEventListener("input", () => this.drawPreview());
    this.caption = el("p", "", "hint");
    this.download = el("a", "Download");
    this.download.dataset["testid"] = "received-download";
    this.viewer.append(this.image, controls, this.caption, this.download);
    this.viewer.hidden = true;
    body.append(scroll, this.viewer);
    this.root.replaceChildren(head, this.status, body);
  }

  /** A new run: its products fetched (a run without a ground folder says so). */
  async show(run: string): Promise<void> {
    this.run = run;
    this.products = [];
    this.picked = null;
    this.viewer.hidden = true;
    this.table.replaceChildren();
    this.status.textContent = "Loading what the ground received…";
    let products: ReceivedProduct[];
    let reason: string | null;
    try {
      ({ products, reason } = await getReceived(run));
    } catch (err) {
      if (this.run !== run) return;
      this.status.textContent = `The received products could not be listed: ${err instanceof Error ? err.message : String(err)}`;
      return;
    }
    if (this.run !== run) return;
    this.products = products;
    if (reason !== null) {
      this.status.textContent = `Nothing received: ${reason}.`;
      this.drawTable();
      return;
    }
    const complete = products.filter((p) => p.complete).length;
    const bytes = products.reduce((a, p) => a + p.verified_bytes, 0);
    this.status.textContent = `${products.length} products on the ground, ${complete} complete, ${formatBytes(bytes)} verified.`;
    this.drawTable();
  }

  private drawTable(): void {
    const run = this.run;
    if (run === null) return;
    const want = this.filter.value as Filter;
    const shown = this.products.filter((p) => want === "all" || p.kind === want);
    const head = el("thead");
    const hr = el("tr");
    for (const h of [
      "product",
      "kind",
      "layers",
      "bytes (verified / total)",
      "first",
      "complete",
      "",
    ])
      hr.append(el("th", h));
    head.append(hr);
    const body = el("tbody");
    for (const p of shown) {
      const tr = el("tr");
      tr.dataset["testid"] = "received-row";
      tr.dataset["key"] = p.key;
      if (p.key === this.picked?.key) tr.classList.add("selected");
      const layered = p.kind === "image" || p.kind === "dem_tile";
      const name = el("td");
      if (layered && p.layers_received > 0) {
        const button = el("button", p.product_id, "linkish");
        button.type = "button";
        button.dataset["testid"] = "received-view";
        button.title = "show it decoded";
        button.addEventListener("click", () => this.pick(p));
        name.append(button);
      } else {
        name.textContent = p.product_id;
      }
      const layers = p.layers_total === null ? "–" : `${p.layers_received} / ${p.layers_total}`;
      const link = el("a", "download");
      if (p.verified_bytes > 0) {
        link.href = downloadUrl(run, p.key);
        link.setAttribute("download", "");
      }
      tr.append(
        name,
        el("td", KIND_LABEL[p.kind]),
        el("td", layers, "num"),
        el("td", `${formatBytes(p.verified_bytes)} / ${formatBytes(p.total_bytes)}`, "num"),
        el("td", fmtTime(p.first_s), "num"),
        el("td", p.complete ? fmtTime(p.complete_s) : "not yet", "num"),
        el("td"),
      );
      if (p.verified_bytes > 0) tr.lastElementChild!.append(link);
      body.append(tr);
    }
    if (shown.length === 0) {
      const tr = el("tr");
      const td = el("td", "None of this kind.", "hint");
      td.colSpan = 7;
      tr.append(td);
      body.append(tr);
    }
    this.table.replaceChildren(head, body);
  }

  private pick(p: ReceivedProduct): void {
    this.picked = p;
    this.slider.max = String(p.layers_received);
    this.slider.value = String(p.layers_received);
    this.slider.disabled = p.layers_received < 2;
    this.viewer.hidden = false;
    for (const tr of this.table.querySelectorAll<HTMLTableRowElement>("tr[data-key]"))
      tr.classList.toggle("selected", tr.dataset["key"] === p.key);
    this.drawPreview();
  }

  private drawPreview(): void {
    const p = this.picked;
    if (!p || this.run === null) return;
    const n = Number(this.slider.value);
    const total = p.layers_total ?? p.layers_received;
    const size = p.layer_bytes?.[n - 1];
    this.sliderText.textContent = ` ${n} of ${total}${size === undefined ? "" : ` · ${formatBytes(size)}`}`;
    this.image.src = previewUrl(this.run, p.key, n);
    this.caption.textContent =
      p.kind === "dem_tile"
        ? `${p.product_id}: heights over the tile's range (transparent: no data), ${n} layer${n === 1 ? "" : "s"}`
        : `${p.product_id}: the frame's companded samples, ${n} layer${n === 1 ? "" : "s"} of the ${p.layers_received} the ground holds`;
    this.download.href = downloadUrl(this.run, p.key);
    this.download.setAttribute("download", "");
    this.download.textContent = `Download ${p.product_id} (${formatBytes(p.verified_bytes)}, as received)`;
  }
}
