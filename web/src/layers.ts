// The run's map layers on the flight-plane map: the on-board DEM mosaic, the ortho-mosaic and
// the terrain feature classes, as tiles the server cuts from the run's GeoTIFFs (GET
// /api/runs/{id}/layers/{layer}/{z}/{x}/{y}.png) in the map's own CRS, a tick each in a
// control on the map, with a legend: the DEM's colour ramp over its heights, the ortho-mosaic's
// grey stretch, the classes in the paper's colours. The tiles' URL holds the file's version,
// so a mosaic rewritten during a flight is drawn anew when `refresh` finds a new one.

import * as L from "leaflet";

import type { LayerInfo, LayerList } from "./api";
import { getLayers, layerTileUrl } from "./api";

/** The layers' order in the control, and how opaque each is drawn. */
const LAYERS: { name: LayerInfo["name"]; label: string; opacity: number }[] = [
  { name: "ortho", label: "ortho-mosaic", opacity: 1 },
  { name: "dem", label: "DEM mosaic", opacity: 0.85 },
  { name: "features", label: "feature classes", opacity: 0.8 },
];

/** What the tile layer below reaches of Leaflet's GridLayer internals (Leaflet 1.9). */
interface TileRecord {
  el: HTMLImageElement;
  coords: L.Coords;
}
interface GridInternals {
  _map: L.Map | null;
  _tiles: Record<string, TileRecord>;
  _tileZoom: number;
  fire(type: string, data: object): void;
}
type GridLayerMethods = {
  _removeTile(this: GridInternals, key: string): void;
  _tileReady(this: GridInternals, coords: L.Coords, err: Error | null, tile: HTMLElement): void;
};
const gridLayer = L.GridLayer.prototype as unknown as GridLayerMethods;

const ignore = (): void => {};

/** A tile layer that cancels a tile's download by dropping its `src`. Leaflet points the tile
 * at a `data:` image instead, which the page's Content-Security-Policy (images from the
 * server only) refuses, with an error in the console for each tile. */
const QuietTileLayer = L.TileLayer.extend({
  _abortLoading(this: GridInternals): void {
    for (const [key, tile] of Object.entries(this._tiles)) {
      if (tile.coords.z === this._tileZoom) continue;
      tile.el.onload = ignore;
      tile.el.onerror = ignore;
      if (!tile.el.complete) {
        tile.el.removeAttribute("src");
        tile.el.remove();
        delete this._tiles[key];
        this.fire("tileabort", { tile: tile.el, coords: tile.coords });
      }
    }
  },
  _removeTile(this: GridInternals, key: string): void {
    const tile = this._tiles[key];
    if (!tile) return;
    tile.el.removeAttribute("src");
    gridLayer._removeTile.call(this, key);
  },
  _tileReady(this: GridInternals, coords: L.Coords, err: Error | null, tile: HTMLElement): void {
    if (!this._map || (tile && !tile.getAttribute("src"))) return;
    gridLayer._tileReady.call(this, coords, err, tile);
  },
}) as unknown as new (url: string, options: L.TileLayerOptions) => L.TileLayer;

/** The least time between two looks at the layers' versions, ms. */
const REFRESH_MS = 2000;

function fmtHeight(m: number): string {
  return `${m.toFixed(0).replace(/^-/, "−")} m`;
}

/** The map layers of the run shown, with their control and legend. */
export class MapLayers {
  private readonly map: L.Map;
  private readonly box: HTMLDivElement;
  private readonly list: HTMLUListElement;
  private readonly legend: HTMLDivElement;
  private readonly tiles = new Map<string, L.TileLayer>();
  private readonly wanted = new Set<string>();
  private info = new Map<string, LayerInfo>();
  private run: string | null = null;
  private last = 0;
  private timer: number | null = null;
  private control: L.Control | null = null;

  constructor(map: L.Map) {
    this.map = map;
    this.box = L.DomUtil.create("div", "map-layers") as HTMLDivElement;
    this.box.dataset["testid"] = "map-layers";
    const title = document.createElement("div");
    title.className = "map-layers-title";
    title.textContent = "Layers";
    this.list = document.createElement("ul");
    this.legend = document.createElement("div");
    this.legend.className = "map-layers-legend";
    this.legend.dataset["testid"] = "layer-legend";
    this.box.append(title, this.list, this.legend);
    L.DomEvent.disableClickPropagation(this.box);
    L.DomEvent.disableScrollPropagation(this.box);
  }

  /** A new run: its layers listed (none shown until ticked; the ticks are kept). The control
   * appears on the map with the first run. */
  async show(run: string): Promise<void> {
    if (!this.control) {
      const Control = L.Control.extend({ onAdd: () => this.box });
      this.control = new Control({ position: "topright" }).addTo(this.map);
    }
    this.run = run;
    for (const layer of this.tiles.values()) layer.remove();
    this.tiles.clear();
    this.info.clear();
    this.list.replaceChildren();
    this.legend.replaceChildren();
    let list: LayerList;
    try {
      list = await getLayers(run);
    } catch (err) {
      if (this.run !== run) return;
      const note = this.note("The run's layers could not be listed.");
      note.title = err instanceof Error ? err.message : String(err);
      this.list.replaceChildren(note);
      return;
    }
    if (this.run !== run) return;
    this.last = Date.now();
    this.info = new Map(list.layers.map((l) => [l.name, l]));
    const why = new Map(list.missing.map((m) => [m.name, m.reason]));
    for (const spec of LAYERS) {
      const li = document.createElement("li");
      const label = document.createElement("label");
      const box = document.createElement("input");
      box.type = "checkbox";
      box.dataset["testid"] = `layer-${spec.name}`;
      const layer = this.info.get(spec.name);
      box.disabled = layer === undefined;
      box.checked = layer !== undefined && this.wanted.has(spec.name);
      label.title = layer
        ? `${layer.title}: ${layer.file}, ${layer.cell_m.toFixed(1)} m cells`
        : (why.get(spec.name) ?? "not in this run");
      box.addEventListener("change", () => {
        if (box.checked) this.wanted.add(spec.name);
        else this.wanted.delete(spec.name);
        this.draw();
      });
      label.append(box, ` ${spec.label}`);
      li.append(label);
      this.list.append(li);
    }
    this.draw();
  }

  /** Look again at the layers' versions (a DEM tile went into the mosaic): a layer whose
   * file changed is drawn anew. At most every two seconds; a later call is kept for then. */
  refresh(): void {
    if (this.run === null || this.timer !== null) return;
    const wait = Math.max(0, this.last + REFRESH_MS - Date.now());
    this.timer = window.setTimeout(() => {
      this.timer = null;
      void this.reload();
    }, wait);
  }

  private async reload(): Promise<void> {
    const run = this.run;
    if (run === null) return;
    this.last = Date.now();
    let list: LayerList;
    try {
      list = await getLayers(run);
    } catch {
      return; // Being written (503): the next update looks again.
    }
    if (this.run !== run) return;
    const before = [...this.info.keys()].sort().join(",");
    const now = list.layers
      .map((l) => l.name)
      .sort()
      .join(",");
    if (before !== now) {
      // A layer came (the mosaic's first pair) or went: list them again.
      void this.show(run);
      return;
    }
    for (const layer of list.layers) {
      const old = this.info.get(layer.name);
      this.info.set(layer.name, layer);
      const shown = this.tiles.get(layer.name);
      if (old && old.version !== layer.version && shown) {
        // A new layer, not setUrl: Leaflet 1.9's redraw asks for tiles at the map's
        // fractional zoom (-3.75), which is no tile zoom.
        shown.remove();
        this.tiles.delete(layer.name);
      }
    }
    this.draw();
  }

  private draw(): void {
    if (this.run === null) return;
    for (const spec of LAYERS) {
      const layer = this.info.get(spec.name);
      const on = layer !== undefined && this.wanted.has(spec.name);
      const shown = this.tiles.get(spec.name);
      if (on && !shown) {
        this.tiles.set(spec.name, this.tileLayer(this.run, layer, spec.opacity));
      } else if (!on && shown) {
        shown.remove();
        this.tiles.delete(spec.name);
      }
    }
    // The classes over the DEM over the ortho-mosaic, whatever the order they were ticked in.
    for (const spec of LAYERS) this.tiles.get(spec.name)?.bringToFront();
    this.drawLegend();
  }

  private tileLayer(run: string, layer: LayerInfo, opacity: number): L.TileLayer {
    const [x0, y0, x1, y1] = layer.bounds_m;
    const tiles = new QuietTileLayer(layerTileUrl(run, layer), {
      tileSize: 256,
      // The map's zooms, each drawn from the server's nearest (it serves layer.zoom).
      minZoom: this.map.getMinZoom(),
      maxZoom: this.map.getMaxZoom(),
      minNativeZoom: layer.zoom[0],
      maxNativeZoom: layer.zoom[1],
      bounds: L.latLngBounds(L.latLng(y0, x0), L.latLng(y1, x1)),
      opacity,
      noWrap: true,
      className: `layer-tiles layer-tiles-${layer.name}`,
      attribution: "",
    });
    tiles.on("tileerror", () => this.refresh());
    tiles.addTo(this.map);
    return tiles;
  }

  private drawLegend(): void {
    const parts: HTMLElement[] = [];
    for (const spec of LAYERS) {
      const layer = this.info.get(spec.name);
      if (!layer || !this.tiles.has(spec.name)) continue;
      const part = document.createElement("div");
      part.className = "layer-legend";
      part.dataset["testid"] = `legend-${layer.name}`;
      const head = document.createElement("div");
      head.className = "layer-legend-title";
      head.textContent = layer.title;
      part.append(head);
      if (layer.name === "features" && layer.classes) {
        const ul = document.createElement("ul");
        for (const c of layer.classes) {
          const li = document.createElement("li");
          const sw = document.createElement("span");
          sw.className = "class-swatch";
          sw.style.backgroundColor = c.colour;
          li.append(sw, c.name);
          ul.append(li);
        }
        part.append(ul);
        if (layer.block_cells && layer.block_cells > 1)
          part.title = `on the DEM averaged over ${layer.block_cells}×${layer.block_cells} cells (${layer.cell_m.toFixed(1)} m), as the flight's coarse science level`;
      } else if (layer.range) {
        const bar = document.createElement("div");
        bar.className = "ramp-bar";
        const stops =
          layer.name === "dem" && layer.ramp
            ? layer.ramp.map(([s, c]) => `${c} ${(100 * s).toFixed(0)}%`).join(", ")
            : "#000 0%, #fff 100%";
        bar.style.background = `linear-gradient(to right, ${stops})`;
        const ends = document.createElement("div");
        ends.className = "ramp-ends";
        const [lo, hi] = layer.range;
        const low = document.createElement("span");
        const high = document.createElement("span");
        low.textContent = layer.name === "dem" ? fmtHeight(lo) : lo.toFixed(3);
        high.textContent = layer.name === "dem" ? fmtHeight(hi) : hi.toFixed(3);
        ends.append(low, high);
        part.append(bar, ends);
        if (layer.unit) part.title = layer.unit;
      }
      parts.push(part);
    }
    this.legend.replaceChildren(...parts);
    this.legend.hidden = parts.length === 0;
  }

  private note(text: string): HTMLLIElement {
    const li = document.createElement("li");
    li.className = "hint";
    li.textContent = text;
    return li;
  }
}
