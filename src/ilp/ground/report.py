"""The HTML report of a run folder: self-contained (figures inlined), readable offline.

It reads only the run folder (``summary.json``, ``trajectory.csv``, ``footprints.json``, the
frames and the DEM products), so the same report serves simulated and hardware flights.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
from datetime import datetime
from pathlib import Path
from typing import Any

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import rasterio
from matplotlib.artist import Artist
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon
from numpy.typing import NDArray
from rasterio.enums import Resampling

from ilp.dem import Dem, read_dem, read_window
from ilp.errors import InputError

__all__ = ["format_area", "format_length", "hillshade", "read_trajectory", "write_report"]


def format_length(m: float) -> str:
    """A length in the unit a reader wants: km from 1 km up, m from 1 m, else cm."""
    if not math.isfinite(m):
        return "–"
    if abs(m) >= 1000.0:
        return f"{m / 1e3:.2f} km"
    if abs(m) >= 1.0:
        return f"{m:.1f} m"
    return f"{m * 100:.1f} cm"


def format_area(m2: float) -> str:
    """An area in km² from 0.01 km² up, else in m²."""
    if not math.isfinite(m2):
        return "–"
    return f"{m2 / 1e6:.2f} km²" if m2 >= 1e4 else f"{m2:.2f} m²"


#: Columns of trajectory.csv that hold text, not numbers.
_TEXT_COLUMNS = ("utc", "nav_method", "fault", "fix_reason", "science_levels", "science_system")


def read_trajectory(path: Path) -> dict[str, NDArray[np.float64]]:
    """trajectory.csv as columns of floats (empty cells are NaN; text columns are dropped)."""
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        names = reader.fieldnames or []
    out: dict[str, NDArray[np.float64]] = {}
    for name in names:
        if name in _TEXT_COLUMNS:
            continue
        try:
            out[name] = np.array([float(r[name]) if r[name] else np.nan for r in rows])
        except ValueError as exc:
            raise InputError(f"{path}: column {name} has a non-numeric value ({exc})") from None
    return out


def hillshade(
    dem: Dem, azimuth_deg: float = 315.0, altitude_deg: float = 45.0
) -> NDArray[np.float64]:
    """Shaded relief in [0, 1] of a DEM in metres (cell size from its transform)."""
    z = dem.as_float()
    z = np.where(np.isfinite(z), z, np.nanmean(z))
    rx, ry = dem.resolution
    dz_drow, dz_dcol = np.gradient(z, ry, rx)
    # Rows run south, so the northward slope is −dz/drow.
    dz_dx, dz_dy = dz_dcol, -dz_drow
    az = math.radians(azimuth_deg)
    alt = math.radians(altitude_deg)
    light = np.array([math.sin(az) * math.cos(alt), math.cos(az) * math.cos(alt), math.sin(alt)])
    norm = np.sqrt(dz_dx**2 + dz_dy**2 + 1.0)
    shade = (-dz_dx * light[0] - dz_dy * light[1] + light[2]) / norm
    return np.clip(shade, 0.0, 1.0)


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _img(data_b64: str, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data_b64}">'


def _plot_unit(span_m: float) -> tuple[float, str]:
    """Divisor and name of the axis unit for a plot spanning ``span_m`` metres."""
    return (1e3, "km") if span_m >= 2000.0 else (1.0, "m")


def _extent(dem: Dem, scale: float) -> tuple[float, float, float, float]:
    x0, y0, x1, y1 = dem.bounds
    return (x0 / scale, x1 / scale, y0 / scale, y1 / scale)


def _track_figure(traj: dict[str, NDArray[np.float64]], dem: Dem | None, prints: list[Any]) -> str:
    fig, ax = plt.subplots(figsize=(9, 6))
    span = float(np.ptp(traj["true_x_m"]) + np.ptp(traj["true_y_m"]))
    if dem is not None:
        x0, y0, x1, y1 = dem.bounds
        span = max(x1 - x0, y1 - y0)
    k, unit = _plot_unit(span)
    if dem is not None:
        ax.imshow(hillshade(dem), cmap="gray", extent=_extent(dem, k), origin="upper")
        z = dem.as_float()
        im = ax.imshow(z, cmap="terrain", alpha=0.35, extent=_extent(dem, k), origin="upper")
        fig.colorbar(
            im, ax=ax, label="true height (m)", orientation="horizontal", fraction=0.05, pad=0.12
        )
    for fp in prints:
        poly = np.asarray(fp["polygon_xy_m"]) / k
        ax.add_patch(Polygon(poly, closed=True, fill=False, lw=0.5, ec="tab:orange", alpha=0.7))
    ax.plot(
        traj["true_x_m"] / k,
        traj["true_y_m"] / k,
        "-",
        color="tab:red",
        lw=1.5,
        label="true track",
    )
    if np.isfinite(traj.get("est_x_m", np.array([np.nan]))).any():
        ax.plot(
            traj["est_x_m"] / k,
            traj["est_y_m"] / k,
            "--",
            color="tab:blue",
            label="estimated track",
        )
    if np.isfinite(traj.get("fused_x_m", np.array([np.nan]))).any():
        fused_xy = (traj["fused_x_m"] / k, traj["fused_y_m"] / k)
        ax.plot(*fused_xy, "-", color="tab:green", label="fused track")
    found = np.isfinite(traj.get("fix_x_m", np.array([np.nan])))
    if found.any():
        fx, fy = traj["fix_x_m"][found] / k, traj["fix_y_m"][found] / k
        ax.plot(fx, fy, "+", color="k", ms=9, label="absolute fixes (2σ circles)")
        for x, y, sig in zip(fx, fy, _fix_sigma_m(traj)[found], strict=True):
            ax.add_patch(Circle((x, y), 2.0 * sig / k, fill=False, ec="k", lw=0.8))
    ax.plot(traj["true_x_m"][:1] / k, traj["true_y_m"][:1] / k, "o", color="tab:red")
    ax.set_xlabel(f"east ({unit}, flight plane)")
    ax.set_ylabel(f"north ({unit}, flight plane)")
    ax.set_aspect("equal")
    ax.legend(loc="best")
    ax.set_title("Track and frame footprints on the true terrain")
    return _png(fig)


def _altitude_figure(traj: dict[str, NDArray[np.float64]]) -> str:
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    steps = np.hypot(np.diff(traj["true_x_m"]), np.diff(traj["true_y_m"]))
    k, unit = _plot_unit(float(steps.sum()))
    dist = np.concatenate([[0.0], np.cumsum(steps)]) / k
    ax1.plot(dist, traj["true_alt_m"], label="balloon altitude")
    ax1.plot(dist, traj["true_ground_m"], label="ground under the balloon")
    ax1.set_ylabel("height above datum (m)")
    ax1.legend(loc="best")
    ax2.plot(dist, traj["true_height_agl_m"], label="true height above ground")
    ax2.plot(dist, traj["altimeter_range_m"], ".", ms=3, label="altimeter range")
    ax2.set_xlabel(f"distance travelled ({unit})")
    ax2.set_ylabel("m")
    ax2.legend(loc="best")
    ax1.set_title("Altitude profile")
    return _png(fig)


def _cycle_figure(
    traj: dict[str, NDArray[np.float64]], overlaps: list[float], wanted: float
) -> str:
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.5))
    ax1.plot(traj["frame"], traj["cycle_s"], ".-")
    ax1.set_xlabel("frame")
    ax1.set_ylabel("cycle time (s)")
    ax1.set_title("Frame cycle from the overlap rule")
    if overlaps:
        ax2.plot(traj["frame"][1 : len(overlaps) + 1], np.asarray(overlaps) * 100, ".-")
    ax2.axhline(wanted * 100, color="k", ls=":", label="wanted")
    ax2.set_xlabel("frame")
    ax2.set_ylabel("forward overlap (%)")
    ax2.set_title("Measured overlap with the previous frame")
    ax2.legend(loc="best")
    return _png(fig)


def _frames_figure(run: Path, traj: dict[str, NDArray[np.float64]], n: int = 4) -> str | None:
    frames = traj["frame"].astype(int)
    if frames.size == 0:
        return None
    picks = sorted(set(np.linspace(0, frames.size - 1, min(n, frames.size)).round().astype(int)))
    fig, axes = plt.subplots(1, len(picks), figsize=(3.2 * len(picks), 3.4), squeeze=False)
    for ax, i in zip(axes[0], picks, strict=True):
        path = run / "frames" / f"frame_{frames[i]:05d}.png"
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        ax.axis("off")
        if img is None:
            ax.set_title(f"frame {frames[i]}: missing")
            continue
        small = cv2.resize(
            img, (256, int(256 * img.shape[0] / img.shape[1])), interpolation=cv2.INTER_AREA
        ).astype(float)
        lo, hi = np.percentile(small, [0.5, 99.5])
        ax.imshow(np.clip((small - lo) / max(hi - lo, 1.0), 0, 1), cmap="gray")
        ax.set_title(f"frame {frames[i]}, t = {traj['t_s'][i]:.0f} s")
    return _png(fig)


def _dem_figure(dem: Dem, title: str) -> str:
    fig, ax = plt.subplots(figsize=(5, 4))
    im = ax.imshow(dem.as_float(), cmap="terrain", origin="upper")
    if dem.crs is None or dem.crs.is_projected:
        # Shading needs metres on both axes; a geographic grid is shown by height alone.
        ax.imshow(hillshade(dem), cmap="gray", alpha=0.35, origin="upper")
    fig.colorbar(im, ax=ax, label="m", shrink=0.8)
    ax.set_title(f"{title}\n{dem.shape[1]}×{dem.shape[0]} cells")
    ax.axis("off")
    return _png(fig)


def _estimate_text(e: dict[str, Any]) -> str:
    if not e["available"]:
        return f"not available: {e.get('reason', '')}"
    drift = e.get("drift_pct_of_distance_after_frame_10") or {}
    head = e.get("heading_error_deg") or {}
    return (
        f"{e['method']}: {e['frames_localised']} frames localised, {e['frames_lost']} lost; "
        f"horizontal error after frame 10 at most {_num(drift.get('max'), '{:.2f}')} % of the "
        f"distance travelled (final {_num(drift.get('final'), '{:.2f}')} %); heading error "
        f"at most {_num(head.get('max'), '{:.2f}')}°; altitude error at most "
        f"{_num(e.get('altitude_error_pct_of_height_max'), '{:.2f}')} % of the height above "
        f"ground, the height above its own reconstructed ground within "
        f"{_num(e.get('height_agl_error_pct_max'), '{:.2f}')} %"
    ) + _fused_text(e.get("fused") or {})


def _fused_text(f: dict[str, Any]) -> str:
    """The fused estimate beside the relative chain, when the flight fused absolute fixes."""
    if not f.get("available") or "relative_only" not in f:
        return ""
    rel = f["relative_only"]

    def m(d: dict[str, Any]) -> str:
        return f"{_num(d['max'], '{:.0f}')} m (final {_num(d['final'], '{:.0f}')} m)"

    return (
        f". Fused with {f['fixes_accepted']} of {f['fixes_attempted']} absolute fixes: "
        f"horizontal error at most {m(f['horizontal_error_m'])} against the relative "
        f"chain's {m(rel['horizontal_error_m'])}; altitude error at most "
        f"{m(f['altitude_error_m'])} against {m(rel['altitude_error_m'])}"
    )


def _fix_sigma_m(traj: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
    """Each fix's horizontal σ (major axis) as the fusion took it, or the match's own σ in a
    run folder without the fused covariance."""
    sig = traj["fix_sigma_m"]
    if "fix_cov_xx_m2" not in traj:
        return sig
    xx, xy, yy = traj["fix_cov_xx_m2"], traj["fix_cov_xy_m2"], traj["fix_cov_yy_m2"]
    major = 0.5 * (xx + yy) + np.sqrt(0.25 * (xx - yy) ** 2 + xy**2)
    return np.where(np.isfinite(major), np.sqrt(major), sig)


def _error_figure(traj: dict[str, NDArray[np.float64]]) -> str:
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    steps = np.hypot(np.diff(traj["true_x_m"]), np.diff(traj["true_y_m"]))
    dist = np.concatenate([[0.0], np.cumsum(steps)])
    k, unit = _plot_unit(float(dist[-1]))
    horiz = np.hypot(traj["est_x_m"] - traj["true_x_m"], traj["est_y_m"] - traj["true_y_m"])
    vert = traj["est_alt_m"] - traj["true_alt_m"]
    ax1.plot(dist / k, horiz, ".-", label="horizontal (relative only)")
    if np.isfinite(traj.get("fused_x_m", np.array([np.nan]))).any():
        fused = np.hypot(traj["fused_x_m"] - traj["true_x_m"], traj["fused_y_m"] - traj["true_y_m"])
        ax1.plot(dist / k, fused, ".-", color="tab:green", label="horizontal (fused)")
    ax1.plot(dist / k, np.abs(vert), ".-", label="|altitude| (relative only)")
    if np.isfinite(traj.get("fused_alt_m", np.array([np.nan]))).any():
        fused_z = np.abs(traj["fused_alt_m"] - traj["true_alt_m"])
        ax1.plot(dist / k, fused_z, ".-", color="tab:olive", label="|altitude| (fused)")
    ax1.plot(dist / k, 0.01 * dist, "k:", label="1 % of distance")
    ax1.set_xlabel(f"distance travelled ({unit})")
    ax1.set_ylabel("error (m)")
    ax1.legend(loc="best")
    ax1.set_title("Estimate error")
    with np.errstate(divide="ignore", invalid="ignore"):
        pct = np.where(dist > 0, 100.0 * horiz / dist, np.nan)
    ax2.plot(dist / k, pct, ".-")
    ax2.axhline(1.0, color="k", ls=":")
    ax2.set_xlabel(f"distance travelled ({unit})")
    ax2.set_ylabel("% of distance travelled")
    ax2.set_title("Horizontal drift")
    return _png(fig)


def _read_decimated(path: Path, max_px: int = 1400) -> Dem:
    """A raster read at most ``max_px`` cells on its long side (nearest, for plotting)."""
    with rasterio.open(path) as src:
        step = max(1, math.ceil(max(src.width, src.height) / max_px))
        shape = (max(1, src.height // step), max(1, src.width // step))
        data = src.read(1, out_shape=shape, resampling=Resampling.nearest)
        transform = src.transform @ src.transform.scale(src.width / shape[1], src.height / shape[0])
        nodata = src.nodata
        crs = src.crs
    return Dem(data, transform, crs, nodata)


def _dem_text(d: dict[str, Any]) -> str:
    if not d.get("available"):
        return f"not available: {d.get('reason', '')}"
    mosaic = d.get("mosaic") or {}
    pair = d.get("pair_rmse_coregistered_m") or {}
    fp = d.get("footprint_measured_fraction") or {}
    gsd = d["gsd_m"]
    return (
        f"{d['pairs']} stereo pairs fused ({d['pairs_skipped']} skipped) on "
        f"{_num(d['cell_m'], '{:.2f}')} m cells over {_num(d['area_km2'])} km²; per pair, "
        "after co-registration, RMSE "
        f"{_num(pair.get('mean'), '{:.2f}')} m mean, {_num(pair.get('max'), '{:.2f}')} m worst "
        f"({_num((pair.get('max') or math.nan) / gsd, '{:.2f}')} GSD); mosaic against the truth "
        f"at the same coordinates (navigation drift included) RMSE "
        f"{_num(mosaic.get('rmse_m'), '{:.2f}')} m, co-registered chunk by chunk "
        f"{_num(mosaic.get('rmse_coregistered_m'), '{:.2f}')} m; footprints measured: median "
        f"{_num((fp.get('median') or math.nan) * 100)} %, least (inner frames) "
        f"{_num((fp.get('min_inner') or math.nan) * 100)} %"
    )


def _mosaic_figure(run: Path, products: dict[str, str]) -> str | None:
    """The DEM mosaic (shaded), its error against the truth and the ortho-mosaic."""
    panels = [
        (key, title)
        for key, title in (
            ("dem", "on-board DEM mosaic (m)"),
            ("dem_error", "DEM minus truth (m)"),
            ("ortho", "ortho-mosaic"),
        )
        if products.get(key) and (run / products[key]).is_file()
    ]
    if not panels:
        return None
    rasters = [_read_decimated(run / products[key]) for key, _ in panels]
    x0, y0, x1, y1 = rasters[0].bounds
    k, unit = _plot_unit(max(x1 - x0, y1 - y0))
    wide = (x1 - x0) >= (y1 - y0)
    fig, axes = plt.subplots(
        len(panels) if wide else 1,
        1 if wide else len(panels),
        figsize=(10, 2.6 * len(panels)) if wide else (4.2 * len(panels), 6),
        squeeze=False,
    )
    for ax, (key, title), dem in zip(axes.ravel(), panels, rasters, strict=True):
        z = dem.as_float()
        ext = _extent(dem, k)
        if key == "dem":
            shade = np.where(np.isfinite(z), hillshade(dem), np.nan)
            ax.imshow(shade, cmap="gray", extent=ext, origin="upper")
            im = ax.imshow(z, cmap="terrain", alpha=0.45, extent=ext, origin="upper")
        elif key == "dem_error":
            finite = z[np.isfinite(z)]
            lim = float(np.percentile(np.abs(finite), 98)) if finite.size else 1.0
            im = ax.imshow(z, cmap="RdBu_r", vmin=-lim, vmax=lim, extent=ext, origin="upper")
        else:
            finite = z[np.isfinite(z)]
            lo, hi = np.percentile(finite, [0.5, 99.5]) if finite.size else (0.0, 1.0)
            im = ax.imshow(z, cmap="gray", vmin=lo, vmax=hi, extent=ext, origin="upper")
        fig.colorbar(im, ax=ax, shrink=0.8)
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.set_xlabel(f"east ({unit})")
        ax.set_ylabel(f"north ({unit})")
    fig.tight_layout()
    return _png(fig)


def _pairs_figure(run: Path, gsd_m: float) -> str | None:
    path = run / "dem_pairs.csv"
    if not path.is_file():
        return None
    with path.open(encoding="utf-8") as fh:
        rows = [r for r in csv.DictReader(fh) if r.get("rmse_coregistered_m")]
    if not rows:
        return None
    frame = np.array([float(r["frame"]) for r in rows])
    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.plot(frame, [float(r["rmse_m"]) for r in rows], ".-", label="absolute")
    ax.plot(frame, [float(r["rmse_coregistered_m"]) for r in rows], ".-", label="co-registered")
    ax.axhline(2.0 * gsd_m, color="k", ls=":", label="2 × GSD")
    ax.set_xlabel("frame (second of the pair)")
    ax.set_ylabel("RMSE against truth (m)")
    ax.set_title("DEM of each stereo pair")
    ax.legend(loc="best")
    return _png(fig)


def _downlink_text(d: dict[str, Any]) -> str:
    lat = d.get("latency_s") or {}
    median = lat.get("median")
    by = d.get("returned_by_richness", {})
    classes = ", ".join(
        f"{name} {c['returned']}/{c['frames']} ({c['complete']} complete)" for name, c in by.items()
    )
    return (
        f"{d['passes']} relay passes ({d['passes_cut_short']} cut short, "
        f"{d.get('passes_incomplete', 0)} ended with work left): {d['goodput_bytes'] / 1e6:.2f} MB "
        f"delivered of {d['pass_bytes'] / 1e6:.1f} MB the passes could carry "
        f"({d['predicted_bytes'] / 1e6:.1f} MB predicted on board). Frames on the ground "
        f"{d['frames_returned']} of {d['frames']}; by richness: {classes}. Products complete "
        f"{d['products_complete']} of {d['products']}. Latency from acquisition to the ground "
        + (
            "n/a"
            if median is None
            else f"median {median / 60:.0f} min, max {lat['max'] / 60:.0f} min"
        )
        + f". Store peak {d['storage_peak_bytes'] / 1e6:.1f} MB of "
        f"{d['capacity_bytes'] / 1e6:.0f} MB; quality lowered on {d['quality_reductions']} "
        f"products ({d['layers_dropped']} layers) under memory pressure. Frames rejected by "
        "the link: "
        + (", ".join(f"{k} {v}" for k, v in d.get("frames_rejected", {}).items()) or "none")
        + f"; {d['retransmitted_bytes'] / 1e3:.0f} kB retransmitted. Store check: "
        + ("clean" if not d.get("store_problems") else f"{len(d['store_problems'])} problems")
        + "."
    )


def _passes_figure(run: Path, start: datetime) -> str | None:
    """The pass timeline (bytes each pass delivered) and the store's occupancy."""
    path = run / "downlink" / "passes.jsonl"
    if not path.exists():
        return None
    passes = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not passes:
        return None
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)

    def hours(utc: str) -> float:
        t = datetime.fromisoformat(utc.replace("Z", "+00:00"))
        return (t - start).total_seconds() / 3600.0

    names = sorted({p["orbiter"] for p in passes})
    colours = dict(zip(names, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    for p in passes:
        a, b = hours(p["aos"]), hours(p["los"])
        width = max(b - a, 0.02)
        c = colours.get(p["orbiter"], "k")
        ax1.bar(a, p["true_bytes"] / 1e6, width=width, align="edge", color=c, alpha=0.25)
        ax1.bar(a, p["goodput_bytes"] / 1e6, width=width, align="edge", color=c)
        if p["cut_short"]:
            ax1.plot(a + width / 2, p["goodput_bytes"] / 1e6, "kx")
    handles: list[Artist] = [Patch(color=colours[name], label=name) for name in names]
    handles.append(Line2D([], [], color="k", marker="x", ls="", label="cut short"))
    ax1.set_ylabel("MB per pass")
    ax1.set_title("Relay passes: capacity (light) and bytes delivered (dark)")
    ax1.legend(handles=handles, loc="best", fontsize=8)
    occ = run / "downlink" / "occupancy.csv"
    if occ.exists():
        with occ.open() as fh:
            rows = list(csv.DictReader(fh))
        if rows:
            t = [hours(r["utc"]) for r in rows]
            stored = [float(r["stored_bytes"]) / 1e6 for r in rows]
            capacity = float(rows[0]["capacity_bytes"]) / 1e6
            ax2.step(t, stored, where="post", label="stored")
            if capacity < 5 * max(max(stored), 1e-9):  # else the line would flatten the curve
                ax2.axhline(capacity, color="k", ls=":", label="capacity")
            ax2.legend(loc="best", fontsize=8)
            ax2.set_title(f"Store occupancy (capacity {capacity:.0f} MB)")
    ax2.set_xlabel("hours since the first frame")
    ax2.set_ylabel("MB in the store")
    return _png(fig)


def _returned_figure(run: Path, n: int = 4) -> str | None:
    """Frames as the ground received them, with the quality each reached."""
    from ilp import codec
    from ilp.ground.receiver import Receiver, ReceiverConfig

    ground = run / "ground"
    if not ground.is_dir():
        return None
    receiver = Receiver(ground, ReceiverConfig(durable=False))
    held = receiver.products()
    frames = sorted(k for k, r in held.items() if k.endswith("/image") and r.verified_bytes)
    if not frames:
        return None
    picks = [
        frames[i]
        for i in sorted(
            set(np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int))
        )
    ]
    fig, axes = plt.subplots(1, len(picks), figsize=(3.2 * len(picks), 3.6), squeeze=False)
    for ax, pid in zip(axes[0], picks, strict=True):
        ax.axis("off")
        rec = held[pid]
        try:
            img = codec.decode_frame(receiver.read(pid)).astype(float)
        except InputError:
            ax.set_title(f"{pid}: not decodable")
            continue
        index = int(pid.split("/")[0].split("-")[1])
        raw = cv2.imread(str(run / "frames" / f"frame_{index:05d}.png"), cv2.IMREAD_UNCHANGED)
        quality = ""
        if raw is not None and raw.shape == img.shape:
            err = img - raw.astype(float)
            peak = float(max(raw.max(), 1))
            quality = f", {20 * np.log10(peak / max(np.sqrt(np.mean(err**2)), 1e-9)):.1f} dB"
        small = cv2.resize(
            img, (256, int(256 * img.shape[0] / img.shape[1])), interpolation=cv2.INTER_AREA
        )
        lo, hi = np.percentile(small, [0.5, 99.5])
        ax.imshow(np.clip((small - lo) / max(hi - lo, 1.0), 0, 1), cmap="gray")
        ax.set_title(
            f"frame {index}: {rec.verified_bytes / 1e3:.0f} kB "
            f"({rec.verified_bytes * 8 / img.size:.2f} bpp){quality}",
            fontsize=9,
        )
    return _png(fig)


def _science_text(s: dict[str, Any]) -> str:
    levels = ", ".join(f"{k}: {v}" for k, v in sorted(s["levels_in_flight"].items())) or "none"
    unrated = ", ".join(f"{v} ({k})" for k, v in s["frames_unrated"].items()) or "none"
    r = s.get("richness") or {}
    frac = s.get("onboard_fraction_of_cycle_max")
    return (
        f"{s['frames_rated']} frames rated (richness {_num(r.get('min'), '{:.2f}')} to "
        f"{_num(r.get('max'), '{:.2f}')}, mean {_num(r.get('mean'), '{:.2f}')}), "
        f"{s['rated_after_flight']} of them after the last frame; not rated: {unrated}. "
        f"Levels run within a cycle: {levels}. Flight computer {s['processor_slowdown']:g}× "
        f"slower than this one: {s['steps_overran']} cycles overran, the busiest used "
        f"{_num(None if frac is None else 100 * frac)} % of its cycle."
    )


def _richness_figure(doc: dict[str, Any]) -> str | None:
    """Richness along the track, and each cycle's share used on the flight computer."""
    rated = [r for r in doc["frames"] if r["richness"] is not None]
    steps = doc["steps"]
    if not rated:
        return None
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(9, 5), sharex=True, height_ratios=(2, 1))
    depth = sorted({len(r["levels"]) for r in rated})
    for d in depth:
        sel = [r for r in rated if len(r["levels"]) == d]
        label = "+".join(sel[0]["levels"])
        ax.plot([r["frame"] for r in sel], [r["richness"] for r in sel], "o", ms=4, label=label)
    ax.plot([r["frame"] for r in rated], [r["richness"] for r in rated], "-", lw=0.6, c="0.6")
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("richness")
    ax.legend(title="levels run", fontsize=8, loc="upper right")
    ax.set_title("Science richness along the track")
    frac = [100 * st["onboard_s"] / st["cycle_s"] for st in steps]
    sci = [100 * doc["processor_slowdown"] * st["science_s"] / st["cycle_s"] for st in steps]
    frames = [st["frame"] for st in steps]
    bx.bar(frames, frac, color="0.75", label="whole step")
    bx.bar(frames, sci, color="tab:green", label="science")
    bx.axhline(100, color="tab:red", lw=0.8)
    bx.set_ylabel("% of the cycle\non board")
    bx.set_xlabel("frame")
    bx.legend(fontsize=8, loc="upper right")
    return _png(fig)


def _draw_geometry(ax: Any, geometry: dict[str, Any], scale: float) -> None:
    # One collection per kind: a frame's hundreds of ridge segments as separate Line2D
    # artists took most of the report's drawing time.
    for kind, colour in (("ridges", "tab:orange"), ("channels", "tab:blue")):
        lines = [np.asarray(line["xy_m"], dtype=float) / scale for line in geometry.get(kind, [])]
        lines = [xy for xy in lines if xy.ndim == 2 and len(xy) > 1]
        if lines:
            ax.add_collection(LineCollection(lines, colors=colour, linewidths=1.0))
    craters = geometry.get("craters", [])
    if craters:
        rims = [Circle((c["x_m"] / scale, c["y_m"] / scale), 0.5 * c["diameter_m"] / scale)
                for c in craters]  # fmt: skip
        ax.add_collection(
            PatchCollection(rims, facecolors="none", edgecolors="tab:red", linewidths=1.2)
        )


def _extremes_figure(run: Path, doc: dict[str, Any], n: int = 3) -> str | None:
    """The highest- and lowest-rated frames: image, and the DEM tile with its segmentation."""
    rated = [r for r in doc["frames"] if r["richness"] is not None and r.get("bounds")]
    dem_path = run / "dem.tif"
    if len(rated) < 2 or not dem_path.is_file():
        return None
    rated.sort(key=lambda r: r["richness"])
    k = min(n, len(rated) // 2)
    picks = [*reversed(rated[-k:]), *rated[:k]]
    fig, axes = plt.subplots(2, len(picks), figsize=(3.0 * len(picks), 6.2), squeeze=False)
    with rasterio.open(dem_path) as src:
        for j, rec in enumerate(picks):
            top, bottom = axes[0, j], axes[1, j]
            top.axis("off")
            img = cv2.imread(str(run / "frames" / f"frame_{rec['frame']:05d}.png"),
                             cv2.IMREAD_UNCHANGED)  # fmt: skip
            rank = "highest" if j < k else "lowest"
            top.set_title(f"{rank}: frame {rec['frame']}\nrichness {rec['richness']:.2f}",
                          fontsize=9)  # fmt: skip
            if img is not None:
                small = cv2.resize(img, (256, int(256 * img.shape[0] / img.shape[1])),
                                   interpolation=cv2.INTER_AREA).astype(float)  # fmt: skip
                lo, hi = np.percentile(small, [0.5, 99.5])
                top.imshow(np.clip((small - lo) / max(hi - lo, 1.0), 0, 1), cmap="gray")
            tile = read_window(src, tuple(rec["bounds"]))
            z = tile.as_float()
            ext = _extent(tile, 1e3)
            bottom.imshow(hillshade(tile), cmap="gray", extent=ext, origin="upper")
            bottom.imshow(np.where(np.isfinite(z), z, np.nan), cmap="terrain", alpha=0.45,
                          extent=ext, origin="upper")  # fmt: skip
            for geometry in rec["geometry"].values():
                _draw_geometry(bottom, geometry, 1e3)
            bottom.set_xlim(ext[0], ext[1])
            bottom.set_ylim(ext[2], ext[3])
            bottom.set_title(" + ".join(rec["levels"]), fontsize=8)
            bottom.tick_params(labelsize=7)
    handles = [
        Line2D([], [], c="tab:orange", label="ridges"),
        Line2D([], [], c="tab:blue", label="channels"),
        Line2D([], [], c="tab:red", marker="o", ls="", mfc="none", label="crater rims"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8)
    fig.supxlabel("km (flight plane)", fontsize=8, y=0.04)
    return _png(fig)


def _table(rows: list[tuple[str, str]]) -> str:
    cells = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    return f"<table>{cells}</table>"


def _num(value: Any, fmt: str = "{:.1f}") -> str:
    if value is None:
        return "–"
    if isinstance(value, float) and not math.isfinite(value):
        return "–"
    return fmt.format(value)


def _summary_rows(s: dict[str, Any]) -> list[tuple[str, str]]:
    truth = s["truth"]
    agl = truth.get("height_agl_m") or {}
    cov = s.get("coverage", {})
    fo = cov.get("forward_overlap") or {}
    alt = s.get("altimeter", {})
    err = alt.get("error_m") or {}
    return [
        ("scenario", f"{s['scenario']['name']} ({s['scenario']['environment']})"),
        ("seed", str(s["seed"])),
        ("start / end (UTC)", f"{s['start_utc']} → {s['end_utc']}"),
        ("frames", str(s["frames"])),
        ("duration", f"{_num(s['duration_s'], '{:.0f}')} s"),
        ("distance travelled", format_length(truth["distance_m"])),
        ("mean ground speed", f"{_num(truth['mean_ground_speed_mps'], '{:.2f}')} m/s"),
        (
            "height above ground",
            f"{_num(agl.get('mean'))} m (min {_num(agl.get('min'))}, max {_num(agl.get('max'))})",
        ),
        ("footprint coverage", format_area(cov.get("area_km2", float("nan")) * 1e6)),
        (
            "forward overlap",
            f"mean {_num(fo.get('mean', float('nan')) * 100 if fo else None)} % "
            f"(wanted {_num(cov.get('wanted_overlap', 0) * 100)} %)",
        ),
        (
            "altimeter",
            f"{alt.get('readings')} readings, {alt.get('dropouts')} drop-outs, "
            f"error std {_num(err.get('std'), '{:.3f}')} m",
        ),
        ("localisation estimate", _estimate_text(s["estimate"])),
        ("DEM", _dem_text(s.get("dem") or {"reason": "not built in this run"})),
        (
            "run time",
            f"{_num(s['timings_s']['total_s'])} s "
            f"({_num(s['timings_s']['per_frame_s'], '{:.2f}')} s per frame)",
        ),
    ]


_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;color:#222}
h1{font-size:1.6em}h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:.2em}
table{border-collapse:collapse}th,td{padding:.25em .8em;border-bottom:1px solid #eee;
text-align:left}th{color:#555;font-weight:600}img{max-width:100%}
.note{color:#666;font-size:.9em}
"""


def write_report(run_dir: str | Path) -> Path:
    """Write ``report.html`` into a run folder from what the folder holds.

    Raises
    ------
    InputError
        If ``summary.json`` or ``trajectory.csv`` is missing or malformed.
    """
    run = Path(run_dir)
    summary_path = run / "summary.json"
    if not summary_path.is_file():
        raise InputError(f"{summary_path}: no such file (is {run} a run folder?)")
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(f"{summary_path}: not valid JSON ({exc})") from None
    traj = read_trajectory(run / "trajectory.csv")
    prints_path = run / "footprints.json"
    prints = json.loads(prints_path.read_text())["footprints"] if prints_path.is_file() else []
    overview = run / "truth" / "overview_dem.tif"
    dem = read_dem(overview) if overview.is_file() else None

    parts = [
        f"<h1>ILP flight report: {html.escape(summary['scenario']['name'])}</h1>",
        "<h2>Summary</h2>",
        _table(_summary_rows(summary)),
        "<h2>Track</h2>",
        _img(_track_figure(traj, dem, prints), "track on the true terrain"),
        "<h2>Altitude</h2>",
        _img(_altitude_figure(traj), "altitude profile"),
        "<h2>Frame cycle and coverage</h2>",
        _img(
            _cycle_figure(
                traj,
                [fp["forward_overlap"] for fp in prints[1:]],
                summary["coverage"]["wanted_overlap"],
            ),
            "cycle and overlap",
        ),
    ]
    frames_png = _frames_figure(run, traj)
    if frames_png:
        parts += [
            "<h2>Sample frames</h2>",
            _img(frames_png, "sample frames"),
            '<p class="note">Raw frames, stretched between the 0.5 and 99.5 percentiles.</p>',
        ]
    refs = []
    for key, title in (
        ("reference_mola", "MOLA-like reference DEM"),
        ("reference_hrsc", "HRSC-like reference DEM"),
    ):
        rel = summary.get("products", {}).get(key)
        if rel and (run / rel).is_file():
            refs.append(_img(_dem_figure(read_dem(run / rel), title), title))
    if refs:
        parts += ["<h2>Orbital reference products</h2>", "".join(refs)]
    parts += ["<h2>Localisation</h2>", f"<p>{html.escape(_estimate_text(summary['estimate']))}</p>"]
    if summary["estimate"]["available"]:
        parts.append(_img(_error_figure(traj), "estimate error against distance travelled"))
    dem_summary = summary.get("dem") or {"reason": "not built in this run"}
    parts += ["<h2>DEM and ortho-mosaic</h2>", f"<p>{html.escape(_dem_text(dem_summary))}</p>"]
    mosaic_png = _mosaic_figure(run, summary.get("products", {}))
    if mosaic_png:
        parts.append(_img(mosaic_png, "DEM mosaic, its error and the ortho-mosaic"))
    pairs_png = _pairs_figure(run, dem_summary.get("gsd_m", math.nan))
    if pairs_png:
        parts.append(_img(pairs_png, "DEM error of each stereo pair"))
    science = summary.get("science")
    science_path = run / "science.json"
    if science and science_path.is_file():
        try:
            doc = json.loads(science_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise InputError(f"{science_path}: not valid JSON ({exc})") from None
        parts += ["<h2>Science richness</h2>", f"<p>{html.escape(_science_text(science))}</p>"]
        png = _richness_figure(doc)
        if png:
            parts.append(_img(png, "richness along the track and the cycle's time used"))
        png = _extremes_figure(run, doc)
        if png:
            parts += [
                _img(png, "highest- and lowest-rated frames with their segmentations"),
                '<p class="note">Top: the frame; bottom: the on-board DEM under it (shaded '
                "relief and height) with what the deeper levels found.</p>",
            ]
    downlink = summary.get("downlink")
    if downlink:
        parts += ["<h2>Store and downlink</h2>", f"<p>{html.escape(_downlink_text(downlink))}</p>"]
        start = datetime.fromisoformat(summary["start_utc"].replace("Z", "+00:00"))
        passes_png = _passes_figure(run, start)
        if passes_png:
            parts.append(_img(passes_png, "relay pass timeline and store occupancy"))
        returned_png = _returned_figure(run)
        if returned_png:
            parts.append(_img(returned_png, "frames as received on the ground"))
    parts += [
        f'<p class="note">ILP {html.escape(summary["ilp_version"])}, summary schema '
        f"{html.escape(summary['schema'])} v{summary['schema_version']}.</p>",
    ]
    page = (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f"<title>ILP report: {html.escape(summary['scenario']['name'])}</title>"
        f"<style>{_CSS}</style></head><body>{''.join(parts)}</body></html>\n"
    )
    out = run / "report.html"
    out.write_text(page, encoding="utf-8")
    return out
