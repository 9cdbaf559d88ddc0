// The map of the flight plane: Leaflet on a metric CRS (no tiles, no globe). A LatLng here is
// (y north, x east) in metres of the flight plane, and zoom 0 is one screen pixel per metre.

import * as L from "leaflet";
import "leaflet/dist/leaflet.css";

import type { Fix, Flight, TrackPoint } from "./flight";
import { MapLayers } from "./layers";
import type { DemTileUpdated, Vec2 } from "./messages";

/** The flight plane (docs/architecture.md): x east, y north, metres; y grows up the screen. */
export const FLIGHT_PLANE_CRS: L.CRS = L.extend({}, L.CRS.Simple, {
  // x east to the right, y north upward; one pixel per metre at zoom 0.
  transformation: new L.Transformation(1, 0, -1, 0),
  // Euclidean distance in metres, which the scale bar reads.
  distance(a: L.LatLng, b: L.LatLng): number {
    return Math.hypot(b.lng - a.lng, b.lat - a.lat);
  },
  infinite: true,
});

const ll = (x_m: number, y_m: number): L.LatLng => L.latLng(y_m, x_m);

export const COLOURS = {
  truth: "#1d1d1d",
  relative: "#e07b00",
  fused: "#1565c0",
  fixAccepted: "#2e7d32",
  fixRefused: "#c62828",
  footprint: "#6d7b8a",
  now: "#d81b60",
} as const;

/** The outline of the 2σ ellipse of a 2×2 covariance (m²) about `centre`, metres. */
export function ellipse2Sigma(centre: Vec2, cov: [Vec2, Vec2], points = 64): Vec2[] {
  const [[a, b], [, c]] = cov;
  const mean = (a + c) / 2;
  const half = Math.hypot((a - c) / 2, b);
  const major = Math.sqrt(Math.max(mean + half, 0));
  const minor = Math.sqrt(Math.max(mean - half, 0));
  const theta = 0.5 * Math.atan2(2 * b, a - c);
  const [cos, sin] = [Math.cos(theta), Math.sin(theta)];
  const out: Vec2[] = [];
  for (let i = 0; i < points; i++) {
    const t = (2 * Math.PI * i) / points;
    const u = 2 * major * Math.cos(t);
    const v = 2 * minor * Math.sin(t);
    out.push([centre[0] + u * cos - v * sin, centre[1] + u * sin + v * cos]);
  }
  return out;
}

export class FlightMap {
  private readonly map: L.Map;
  private readonly footprints = L.layerGroup();
  private readonly fixes = L.layerGroup();
  private readonly tracks: Record<"truth" | "relative" | "fused", L.Polyline>;
  private readonly truthPoints = L.layerGroup();
  private readonly now: L.CircleMarker;
  private readonly footprintLayers = new Map<number, L.Polygon>();
  private fixCount = -1;
  /** The true track's frames, one dot each (click: that frame's thumbnail). */
  private truthDots: L.CircleMarker[] = [];
  private readonly onFrame: (frame: number) => void;
  /** The run's DEM, ortho-mosaic and feature-class tiles, and their control (layers.ts):
   * shown once `layers.show(run)` is called (a finished run's; a live flight has no run yet). */
  readonly layers: MapLayers;

  /** The DEM tiles the gondola built, as the extents its dem_tile_updated messages give
   * (a live flight's growing DEM, before its run's mosaic is written). */
  private readonly demExtents = L.layerGroup();
  private demCount = -1;
  private readonly showDemExtents: boolean;

  constructor(
    container: HTMLElement,
    onFrame: (frame: number) => void,
    options: { demExtents?: boolean } = {},
  ) {
    this.onFrame = onFrame;
    this.showDemExtents = options.demExtents ?? false;
    this.map = L.map(container, {
      crs: FLIGHT_PLANE_CRS,
      minZoom: -14,
      maxZoom: 6,
      zoomSnap: 0.25,
      zoomDelta: 0.5,
      attributionControl: false,
      renderer: L.svg({ padding: 0.5 }),
    });
    this.map.setView([0, 0], -4);
    L.control
      .scale({ metric: true, imperial: false, maxWidth: 160, position: "bottomleft" })
      .addTo(this.map);
    this.addCoordinates();
    this.layers = new MapLayers(this.map);

    this.footprints.addTo(this.map);
    const line = (colour: string, weight: number, opacity: number, dash?: string): L.Polyline =>
      L.polyline([], {
        color: colour,
        weight,
        opacity,
        ...(dash ? { dashArray: dash } : {}),
        // One screen point per frame: never thin the track.
        smoothFactor: 0,
        interactive: false,
      }).addTo(this.map);
    this.tracks = {
      // The truth wide and faint underneath, so the estimates drawn over it stay visible.
      truth: line(COLOURS.truth, 6, 0.35),
      relative: line(COLOURS.relative, 2, 0.95, "6 4"),
      fused: line(COLOURS.fused, 2, 0.95),
    };
    this.truthPoints.addTo(this.map);
    this.fixes.addTo(this.map);
    this.now = L.circleMarker([0, 0], {
      radius: 6,
      color: "#fff",
      weight: 2,
      fillColor: COLOURS.now,
      fillOpacity: 1,
      interactive: false,
    });
    for (const [name, track] of Object.entries(this.tracks)) {
      // The tests and the reader find each track by its name.
      track.getElement()?.setAttribute("data-testid", `track-${name === "truth" ? "true" : name}`);
    }
  }

  /** A new run: forget the last one's layers and fit its whole flight in view. */
  show(flight: Flight): void {
    this.footprints.clearLayers();
    this.footprintLayers.clear();
    this.fixes.clearLayers();
    this.fixCount = -1;
    this.truthPoints.clearLayers();
    this.truthDots = [];
    this.now.remove();
    const bounds = L.latLngBounds([]);
    for (const f of flight.footprints) for (const [x, y] of f.polygon_xy_m) bounds.extend(ll(x, y));
    const x = flight.trajectory.column("true_x_m");
    const y = flight.trajectory.column("true_y_m");
    x.forEach(
      (xi, i) => Number.isFinite(xi) && Number.isFinite(y[i]!) && bounds.extend(ll(xi, y[i]!)),
    );
    this.map.invalidateSize();
    if (bounds.isValid())
      this.map.fitBounds(bounds, { padding: [16, 16], maxZoom: this.map.getMaxZoom() });
    this.update(flight);
  }

  /** Draw what `flight` shows up to its time. */
  update(flight: Flight): void {
    this.setTrack("truth", flight.trueTrack());
    this.updateTruthDots(flight);
    this.setTrack("relative", flight.relativeTrack());
    this.setTrack("fused", flight.fusedTrack());
    this.updateFootprints(flight);
    this.updateFixes(flight.fixes());
    if (this.showDemExtents) this.updateDemExtents(flight.demTiles);
    const truth = flight.trueTrack();
    const last = truth[truth.length - 1];
    if (last) {
      this.now.setLatLng(ll(last.x_m, last.y_m));
      if (!this.map.hasLayer(this.now)) this.now.addTo(this.map);
    } else {
      this.now.remove();
    }
  }

  /** The extents of the DEM tiles built so far, each shaded by its mean height (dark: low,
   * light: high, over the tiles' range) with its heights in its tooltip. */
  private updateDemExtents(tiles: DemTileUpdated[]): void {
    const added = tiles.filter((t) => t.added && t.bounds_m !== null);
    if (added.length === this.demCount) return;
    this.demCount = added.length;
    this.demExtents.clearLayers();
    const mean = (t: DemTileUpdated): number =>
      0.5 * ((t.height_min_m ?? Number.NaN) + (t.height_max_m ?? Number.NaN));
    const means = added.map(mean).filter(Number.isFinite);
    const lo = Math.min(...means);
    const span = Math.max(Math.max(...means) - lo, 1e-9);
    for (const t of added) {
      const [x0, y0, x1, y1] = t.bounds_m!;
      const h = mean(t);
      const grey = Number.isFinite(h) ? Math.round(40 + (200 * (h - lo)) / span) : 128;
      const rect = L.rectangle(L.latLngBounds(ll(x0, y0), ll(x1, y1)), {
        color: COLOURS.fused,
        weight: 1,
        fillColor: `rgb(${grey}, ${grey}, ${Math.min(255, grey + 30)})`,
        fillOpacity: 0.45,
      });
      const heights = Number.isFinite(h)
        ? `${t.height_min_m!.toFixed(1)} to ${t.height_max_m!.toFixed(1)} m`
        : "no height";
      rect.bindTooltip(`DEM tile of frames ${t.reference_frame}–${t.frame}: ${heights}`);
      this.demExtents.addLayer(rect);
    }
    if (!this.map.hasLayer(this.demExtents)) this.demExtents.addTo(this.map);
    this.demExtents.eachLayer((l) => (l as L.Rectangle).bringToBack());
    this.map.getContainer().dataset["demTiles"] = String(added.length);
  }

  /** The container changed size. */
  resize(): void {
    this.map.invalidateSize();
  }

  private setTrack(name: keyof FlightMap["tracks"], points: TrackPoint[]): void {
    const track = this.tracks[name];
    track.setLatLngs(points.map((p) => ll(p.x_m, p.y_m)));
    track.getElement()?.setAttribute("data-points", String(points.length));
  }

  private updateTruthDots(flight: Flight): void {
    const frames = flight.trajectory.column("frame");
    const x = flight.trajectory.column("true_x_m");
    const y = flight.trajectory.column("true_y_m");
    const shown = flight.lastRow() + 1;
    while (this.truthDots.length > shown) this.truthDots.pop()!.remove();
    for (let i = this.truthDots.length; i < shown; i++) {
      const frame = frames[i]!;
      const dot = L.circleMarker(ll(x[i]!, y[i]!), {
        radius: 3,
        color: COLOURS.truth,
        weight: 1,
        fillColor: "#fff",
        fillOpacity: 1,
      });
      dot.bindTooltip(`frame ${frame} (click: its thumbnail)`);
      dot.on("click", () => this.onFrame(frame));
      dot.addTo(this.truthPoints);
      this.truthDots.push(dot);
    }
  }

  private updateFootprints(flight: Flight): void {
    const shown = new Set<number>();
    for (const f of flight.visibleFootprints()) {
      shown.add(f.frame);
      if (this.footprintLayers.has(f.frame)) continue;
      const polygon = L.polygon(
        f.polygon_xy_m.map(([x, y]) => ll(x, y)),
        { color: COLOURS.footprint, weight: 1, opacity: 0.7, fillOpacity: 0.08 },
      );
      const overlap =
        f.forward_overlap === null
          ? ""
          : `, forward overlap ${(100 * f.forward_overlap).toFixed(0)} %`;
      polygon.bindTooltip(`frame ${f.frame}${overlap}`, { sticky: true });
      polygon.on("click", () => this.onFrame(f.frame));
      polygon.addTo(this.footprints);
      polygon.getElement()?.setAttribute("data-testid", "footprint");
      this.footprintLayers.set(f.frame, polygon);
    }
    for (const [frame, polygon] of this.footprintLayers) {
      if (!shown.has(frame)) {
        polygon.remove();
        this.footprintLayers.delete(frame);
      }
    }
  }

  private updateFixes(fixes: Fix[]): void {
    if (fixes.length === this.fixCount) return;
    this.fixCount = fixes.length;
    this.fixes.clearLayers();
    for (const fix of fixes) {
      if (fix.accepted && fix.xy_m) {
        if (fix.covariance_xy_m2) {
          const outline = ellipse2Sigma(fix.xy_m, fix.covariance_xy_m2).map(([x, y]) => ll(x, y));
          L.polygon(outline, {
            color: COLOURS.fixAccepted,
            weight: 1.5,
            fillOpacity: 0.12,
            smoothFactor: 0,
            interactive: false,
          }).addTo(this.fixes);
        }
        const marker = L.circleMarker(ll(fix.xy_m[0], fix.xy_m[1]), {
          radius: 4,
          color: COLOURS.fixAccepted,
          fillColor: COLOURS.fixAccepted,
          fillOpacity: 1,
        });
        const sigma = fix.covariance_xy_m2
          ? `, σ ${Math.sqrt(Math.max(fix.covariance_xy_m2[0][0], fix.covariance_xy_m2[1][1])).toFixed(0)} m`
          : "";
        marker.bindTooltip(`absolute fix of frame ${fix.frame}, accepted${sigma} (ellipse: 2σ)`);
        marker.addTo(this.fixes);
        marker.getElement()?.setAttribute("data-testid", "fix-accepted");
      } else if (fix.bounds_m) {
        const [x0, y0, x1, y1] = fix.bounds_m;
        const box = L.rectangle(L.latLngBounds(ll(x0, y0), ll(x1, y1)), {
          color: COLOURS.fixRefused,
          weight: 1.5,
          dashArray: "4 4",
          fill: false,
        });
        // A node, not a string: Leaflet puts a string tooltip in as HTML, and the reason
        // is text from the run's files.
        const tip = document.createElement("span");
        tip.textContent = `absolute fix of frame ${fix.frame} refused: ${fix.reason ?? "no reason given"}`;
        box.bindTooltip(tip, { sticky: true });
        box.addTo(this.fixes);
        box.getElement()?.setAttribute("data-testid", "fix-refused");
      }
    }
  }

  private addCoordinates(): void {
    const Readout = L.Control.extend({
      onAdd: () => {
        const div = L.DomUtil.create("div", "map-readout");
        div.textContent = "x — m, y — m";
        this.map.on("mousemove", (e: L.LeafletMouseEvent) => {
          div.textContent = `x ${fmtM(e.latlng.lng)}, y ${fmtM(e.latlng.lat)}`;
        });
        return div;
      },
    });
    new Readout({ position: "bottomright" }).addTo(this.map);
  }
}

function fmtM(v: number): string {
  return Math.abs(v) >= 10_000 ? `${(v / 1000).toFixed(2)} km` : `${v.toFixed(0)} m`;
}
