"""Physically based images of the terrain as the nadir camera sees it.

Two stages:

1. :func:`render_radiance` — noise-free scene radiance. Every pixel's ray (camera model with
   distortion, pose) meets the bilinear heightfield (:mod:`ilp.sim.raycast`); at the hit the
   bilinear patch gives the surface normal, the albedo map is interpolated on the same grid,
   and the photometric function (Lambert, or Lunar–Lambert after McEwen 1991) gives the
   reflectance towards the camera. Cast shadows come from a horizon sweep of the terrain along
   the sun azimuth; facets turned away from the sun get no direct light either. A small sky
   term (Martian dust scatters a few per cent of the sunlight) lights shadowed ground. The
   output is the radiance factor I/F: 1 for a white Lambertian surface under a zenith sun.
2. :func:`expose` — the imager: Gaussian optics blur, exposure (automatic or given), PRNU,
   DSNU, shot noise, read noise, quantisation to ``bits`` stored as uint16.

Randomness only enters through the ``rng`` arguments: :meth:`ImagerModel.fixed_patterns` draws
a camera's PRNU / DSNU once, :func:`expose` draws the temporal noise of one frame.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass
from typing import Any

import cv2
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ilp import _validate as check
from ilp.camera import CameraModel
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.sim.raycast import Heightfield, cast_ray_grid, prepare_heightfield, tile_boxes

__all__ = [
    "PHOTOMETRIES",
    "FixedPatterns",
    "ImagerModel",
    "expose",
    "lunar_lambert_l",
    "render_radiance",
    "shadow_ceiling",
]

PHOTOMETRIES = ("lambert", "lunar_lambert")
"""Photometric functions :func:`render_radiance` knows."""

# Stand-in for "no occluder" in the shadow sweep: finite, so that interpolation weights of 0
# never meet an infinity (0 * inf is NaN).
_NO_SHADOW = -1.0e30
# L(g) is tabulated over cos g so the per-pixel cost is an interpolation, not an arccos.
_L_TABLE_SIZE = 2049
# Shot noise is drawn exactly (Poisson) below this many electrons, as a Gaussian above it,
# where the two differ by less than the Poisson skewness 1/sqrt(200).
_POISSON_BELOW_E = 200.0
# Rows per strip and columns per chunk of the column-wise shadow sweep.
_SWEEP_BLOCK = (16, 64)


# ---------------------------------------------------------------------- photometry


def lunar_lambert_l(phase_deg: ArrayLike) -> NDArray[np.float64]:
    """The Lunar–Lambert limb-darkening weight L as a function of phase angle.

    The weight of the Lunar–Lambert function (McEwen 1991) follows McEwen's (1996) cubic fit
    to lunar photometry, ``L(g) = 1 - 0.019 g + 2.42e-4 g² - 1.46e-6 g³`` with g in degrees,
    clipped to [0, 1] (the cubic drops below 0 past g ≈ 104°, beyond its data).

    Parameters
    ----------
    phase_deg : array_like
        Phase angle(s) in degrees.

    Returns
    -------
    ndarray
        L, same shape as the input.
    """
    g = np.asarray(phase_deg, dtype=np.float64)
    return np.clip(1.0 + g * (-0.019 + g * (2.42e-4 + g * -1.46e-6)), 0.0, 1.0)


@functools.cache
def _l_table() -> NDArray[np.float64]:
    cos_g = np.linspace(-1.0, 1.0, _L_TABLE_SIZE)
    return lunar_lambert_l(np.degrees(np.arccos(cos_g)))


# ---------------------------------------------------------------------- shadows


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sweep_rows(
    hgt: NDArray[np.float64],
    reverse: bool,
    off: float,
    drop: float,
    ceil_out: NDArray[np.float32],
) -> None:
    """Shadow ceiling by a sweep over the rows, from row 0 down (or from the last row up).

    ``ceil_out[r, j]`` is the height below which the point at cell centre (r, j) is shadowed
    by the terrain upstream: the shadow surface of the previous row of the sweep (max of
    terrain and its own ceiling), linearly interpolated at column ``j + off``, lowered by
    ``drop`` metres.
    """
    n0, n1 = hgt.shape
    prev = np.empty(n1)
    cur = np.empty(n1)
    step = -1 if reverse else 1
    r = n0 - 1 if reverse else 0
    for j in range(n1):
        ceil_out[r, j] = _NO_SHADOW
        h = hgt[r, j]
        prev[j] = h if h == h else _NO_SHADOW
    k0 = math.floor(off)
    f = off - k0
    for _ in range(1, n0):
        r += step
        for j in range(n1):
            k = j + k0
            if k < 0 or k > n1 - 1:
                up = _NO_SHADOW
            elif k == n1 - 1:
                up = prev[k] if f == 0.0 else _NO_SHADOW
            else:
                up = prev[k] * (1.0 - f) + prev[k + 1] * f
            c = max(up - drop, _NO_SHADOW)
            ceil_out[r, j] = c
            h = hgt[r, j]
            cur[j] = max(h, c) if h == h else c
        prev, cur = cur, prev


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sweep_cols(
    hgt: NDArray[np.float64],
    reverse: bool,
    off: float,
    drop: float,
    ceil_out: NDArray[np.float32],
    block: int,
    chunk: int,
) -> None:
    """Shadow ceiling by a sweep over the columns, from column 0 right (or from the last left).

    The column analogue of :func:`_sweep_rows`: column c inherits the shadow surface of the
    previous column of the sweep at row ``i + off`` (``-1 < off < 1``). Walking whole columns
    would stride through memory, so the grid is taken in strips of ``block`` rows, each swept
    column by column; a strip needs one row of the strip before it (``edge``), which is why
    strips run downwards when ``off < 0`` (rows i - 1 and i upstream) and upwards otherwise.
    Within a strip, ``chunk`` columns at a time are moved through small transposed buffers
    (in cache), so that the grid is read and written along its rows.
    """
    n0, n1 = hgt.shape
    k0 = math.floor(off)
    f = off - k0
    g = 1.0 - f
    down = k0 < 0
    # Row i of a strip starting at i0 sits in slot i - i0 + s0 of the column buffers; the
    # neighbouring strip's row sits in slot e_in, the row handed to the next strip in e_out.
    s0 = 1 if down else 0
    dc = -1 if reverse else 1
    c_first = n1 - 1 if reverse else 0
    edge = np.empty(n1)
    prev = np.empty(block + 1)
    cur = np.empty(block + 1)
    hbuf = np.empty((chunk, block))
    cbuf = np.empty((chunk, block), dtype=np.float32)
    for strip in range((n0 + block - 1) // block):
        if down:
            i0 = strip * block
            i1 = min(i0 + block, n0)
        else:
            i1 = n0 - strip * block
            i0 = max(i1 - block, 0)
        m = i1 - i0
        e_in = 0 if down else m
        e_out = m if down else 0
        has_edge = i0 > 0 if down else i1 < n0
        # Slots whose upstream rows k, k + 1 both lie inside the grid.
        t_lo = 1 if down and i0 == 0 else 0
        t_hi = m - 1 if not down and i1 == n0 else m
        c = c_first
        for t in range(m):
            ceil_out[i0 + t, c] = _NO_SHADOW
            h = hgt[i0 + t, c]
            prev[t + s0] = h if h == h else _NO_SHADOW
        if has_edge:
            prev[e_in] = edge[c]
        edge[c] = prev[e_out]
        for s_a in range(1, n1, chunk):
            nw = min(chunk, n1 - s_a)
            ca = c_first + dc * s_a
            for t in range(m):
                for w in range(nw):
                    hbuf[w, t] = hgt[i0 + t, ca + dc * w]
            for w in range(nw):
                c = ca + dc * w
                # prev[t] and prev[t + 1] hold upstream rows i0 + t + k0 and the next one.
                if t_lo > 0:  # upstream row -1: outside the grid
                    cv = max(_NO_SHADOW - drop, _NO_SHADOW)
                    cbuf[w, 0] = cv
                    h = hbuf[w, 0]
                    cur[s0] = max(h, cv) if h == h else cv
                for t in range(t_lo, t_hi):
                    up = prev[t] * g + prev[t + 1] * f
                    cv = max(up - drop, _NO_SHADOW)
                    cbuf[w, t] = cv
                    h = hbuf[w, t]
                    cur[t + s0] = max(h, cv) if h == h else cv
                if t_hi < m:  # upstream row n0 - 1, the last one
                    t = t_hi
                    up = prev[t] if f == 0.0 else _NO_SHADOW
                    cv = max(up - drop, _NO_SHADOW)
                    cbuf[w, t] = cv
                    h = hbuf[w, t]
                    cur[t + s0] = max(h, cv) if h == h else cv
                if has_edge:
                    cur[e_in] = edge[c]
                edge[c] = cur[e_out]
                # A copy rather than a swap: fixed buffers let the loop above vectorise.
                prev[:] = cur
            for t in range(m):
                for w in range(nw):
                    ceil_out[i0 + t, ca + dc * w] = cbuf[w, t]


def shadow_ceiling(dem: Dem | Heightfield, sun_dir_world: ArrayLike) -> NDArray[np.float32]:
    """Height below which each cell centre lies in the shadow cast by the terrain.

    A horizon sweep in O(rows × cols): rows (or columns, whichever the sun azimuth is closer
    to) are processed from the sun side; each inherits the shadow surface of its upstream
    neighbour, linearly interpolated at the sun azimuth and lowered by the sun's elevation
    over one step. Exact for a sun along a grid axis, within a cell otherwise. Terrain outside
    the grid casts no shadow.

    Parameters
    ----------
    dem : Dem or Heightfield
        The terrain.
    sun_dir_world : array_like of shape (3,)
        Unit vector towards the Sun, world frame (normalised here).

    Returns
    -------
    ndarray of shape (rows, cols), float32
        Shadow ceiling in metres; ``-1e30`` where nothing upstream casts a shadow, ``+inf``
        everywhere when the Sun is at or below the horizon.
    """
    hf = prepare_heightfield(dem)
    s = _unit(sun_dir_world, "sun_dir_world")
    rows, cols = hf.shape
    if s[2] <= 0.0:
        return np.full((rows, cols), np.inf, dtype=np.float32)
    horiz = math.hypot(s[0], s[1])
    if horiz < 1e-12:
        return np.full((rows, cols), _NO_SHADOW, dtype=np.float32)
    tan_e = s[2] / horiz
    # Index steps per metre walked horizontally towards the sun.
    k_col = (s[0] / horiz) / hf.dx
    k_row = (-s[1] / horiz) / hf.dy
    h = hf.heights
    out = np.empty((rows, cols), dtype=np.float32)
    # The kernels walk the grid from the sun side in place: no flipped or transposed copies.
    if abs(k_row) >= abs(k_col):
        _sweep_rows(h, k_row > 0.0, k_col / abs(k_row), tan_e / abs(k_row), out)
    else:
        _sweep_cols(h, k_col > 0.0, k_row / abs(k_col), tan_e / abs(k_col), out, *_SWEEP_BLOCK)
    return out


# ---------------------------------------------------------------------- shading kernel


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _shade(
    dist: NDArray[np.float64],
    hits: NDArray[np.float32],
    origin: NDArray[np.float64],
    hgt: NDArray[np.float64],
    albedo: NDArray[np.float32],
    ceiling: NDArray[np.float32],
    geo: NDArray[np.float64],
    sun: NDArray[np.float64],
    lunar: bool,
    l_fixed: float,
    l_table: NDArray[np.float64],
    ambient: float,
    miss_value: float,
    out: NDArray[np.float32],
) -> None:
    """Radiance factor of every pixel from its hit point (grid units and height)."""
    rows, cols = dist.shape
    nr, nc = hgt.shape
    x0, y0, dx, dy = geo[0], geo[1], geo[2], geo[3]
    idx = 1.0 / dx
    idy = 1.0 / dy
    sx, sy, sz = sun[0], sun[1], sun[2]
    sky = ambient * max(sz, 0.0)
    use_ceiling = ceiling.shape[0] == nr
    sun_up = sz > 0.0
    n_tab = l_table.shape[0] - 1
    fixed = l_fixed == l_fixed
    for v in range(rows):
        for u in range(cols):
            t = dist[v, u]
            if not t == t:
                out[v, u] = miss_value
                continue
            gx = np.float64(hits[v, u, 0])
            gy = np.float64(hits[v, u, 1])
            pz = np.float64(hits[v, u, 2])
            # Unit direction of the ray, camera to hit.
            it = 1.0 / t
            wx = (x0 + gx * dx - origin[0]) * it
            wy = (y0 - gy * dy - origin[1]) * it
            wz = (pz - origin[2]) * it
            j = min(max(math.floor(gx), 0), nc - 2)
            i = min(max(math.floor(gy), 0), nr - 2)
            a = gx - j
            b = gy - i
            h00 = hgt[i, j]
            h01 = hgt[i, j + 1]
            h10 = hgt[i + 1, j]
            h11 = hgt[i + 1, j + 1]
            c3 = h00 - h01 - h10 + h11
            # Gradient of the bilinear patch; grid rows run south, so y flips.
            hx = (h01 - h00 + c3 * b) * idx
            hy = -(h10 - h00 + c3 * a) * idy
            nn = 1.0 / math.sqrt(hx * hx + hy * hy + 1.0)
            nx = -hx * nn
            ny = -hy * nn
            nz = nn
            w00 = (1.0 - a) * (1.0 - b)
            w01 = a * (1.0 - b)
            w10 = (1.0 - a) * b
            w11 = a * b
            alb = (
                w00 * albedo[i, j]
                + w01 * albedo[i, j + 1]
                + w10 * albedo[i + 1, j]
                + w11 * albedo[i + 1, j + 1]
            )
            if not alb == alb:
                alb = 0.0
            mu0 = nx * sx + ny * sy + nz * sz
            # Branch-free from here on: which branch a pixel takes is not predictable, and
            # mispredictions would cost more than the arithmetic of both sides.
            lit = 1.0 if (sun_up and mu0 > 0.0) else 0.0
            if use_ceiling:
                ceil_h = (
                    w00 * ceiling[i, j]
                    + w01 * ceiling[i, j + 1]
                    + w10 * ceiling[i + 1, j]
                    + w11 * ceiling[i + 1, j + 1]
                )
                lit = lit if pz >= ceil_h - 1e-9 * (1.0 + abs(pz)) else 0.0
            mu0p = max(mu0, 0.0)
            if lunar:
                mu = max(-(nx * wx + ny * wy + nz * wz), 0.0)
                cos_g = -(sx * wx + sy * wy + sz * wz)
                q = (min(max(cos_g, -1.0), 1.0) + 1.0) * (0.5 * n_tab)
                k = min(int(q), n_tab - 1)
                fq = q - k
                ll = l_table[k] * (1.0 - fq) + l_table[k + 1] * fq
                ll = l_fixed if fixed else ll
                direct = 2.0 * ll * mu0p / max(mu0p + mu, 1e-300) + (1.0 - ll) * mu0p
            else:
                direct = mu0p
            direct *= lit
            # Isotropic sky: irradiance proportional to the sun's on flat ground, seen
            # through the facet's sky-view factor (1 + n_z) / 2.
            out[v, u] = alb * (direct + sky * 0.5 * (1.0 + nz))


_WORKSPACES = threading.local()


def _workspace(name: str, shape: tuple[int, ...], dtype: type[np.generic]) -> NDArray[Any]:
    """A scratch array kept between frames (per thread).

    Large arrays come from fresh, zero-filled pages on every allocation; at a few tens of
    megabytes per frame that costs milliseconds, so intermediate buffers are reused.
    """
    store: dict[str, NDArray[Any]] = getattr(_WORKSPACES, "arrays", None) or {}
    _WORKSPACES.arrays = store
    arr = store.get(name)
    if arr is None or arr.shape != shape or arr.dtype != dtype:
        arr = np.empty(shape, dtype=dtype)
        store[name] = arr
    return arr


@functools.lru_cache(maxsize=8)
def _camera_tile_boxes(camera: CameraModel) -> NDArray[np.float64]:
    # Depends on the camera's rays only: once per camera, not per frame.
    boxes = tile_boxes(camera.ray_grid())
    boxes.setflags(write=False)
    return boxes


def _unit(vec: ArrayLike, name: str) -> NDArray[np.float64]:
    """The unit vector along ``vec``, a finite non-zero (3,) vector."""
    v = check.finite_array(name, vec, (3,))
    n = float(np.linalg.norm(v))
    if n == 0.0:
        raise InputError(f"{name} must be non-zero, got {vec!r}")
    return v / n


def _albedo_grid(albedo: ArrayLike, shape: tuple[int, int]) -> NDArray[np.float32]:
    a = np.asarray(albedo)
    if a.ndim == 0:
        value = check.non_negative("albedo", a)
        return np.full(shape, value, dtype=np.float32)
    if a.shape != shape:
        raise InputError(f"albedo must have the DEM's shape {shape}, got {a.shape}")
    return np.ascontiguousarray(a, dtype=np.float32)


def render_radiance(
    dem: Dem | Heightfield,
    albedo: ArrayLike,
    camera: CameraModel,
    R_world_from_cam: ArrayLike,
    p_cam_in_world: ArrayLike,
    sun_dir_world: ArrayLike,
    photometry: str = "lunar_lambert",
    *,
    lunar_lambert_weight: float | None = None,
    ambient_frac: float = 0.07,
    miss_value: float = 0.0,
    cast_shadows: bool = True,
) -> NDArray[np.float32]:
    """Noise-free radiance image of the terrain seen by ``camera`` at the given pose.

    Parameters
    ----------
    dem : Dem or Heightfield
        The terrain. Pass a :class:`~ilp.sim.raycast.Heightfield` to reuse the ray-casting
        pyramid and the shadow map between frames.
    albedo : array_like of shape (rows, cols), or float
        Normal albedo at the DEM cell centres (same grid), interpolated bilinearly like the
        heights; NaN counts as 0. A scalar means a uniform albedo.
    camera : CameraModel
        Intrinsics and distortion.
    R_world_from_cam : array_like of shape (3, 3)
        Camera orientation.
    p_cam_in_world : array_like of shape (3,)
        Camera centre in the world frame, metres.
    sun_dir_world : array_like of shape (3,)
        Unit vector towards the Sun, world frame (normalised here).
    photometry : {"lunar_lambert", "lambert"}
        ``"lambert"``: ``I/F = A cos i``. ``"lunar_lambert"`` (McEwen 1991):
        ``I/F = A [2 L cos i / (cos i + cos e) + (1 - L) cos i]``.
    lunar_lambert_weight : float, optional
        A fixed L; by default L follows the phase angle of each pixel
        (:func:`lunar_lambert_l`).
    ambient_frac : float
        Sky irradiance as a fraction of the direct irradiance on flat ground (Martian dust
        scatters ~5–10 %); it reaches every facet through its sky-view factor
        ``(1 + n_z) / 2``, shadowed or not.
    miss_value : float
        Value of pixels whose rays miss the terrain (0 for black sky, or NaN).
    cast_shadows : bool
        Compute cast shadows (facets turned away from the Sun are always unlit).

    Returns
    -------
    ndarray of shape (camera.height, camera.width), float32
        Radiance factor I/F.
    """
    if photometry not in PHOTOMETRIES:
        raise InputError(f"photometry must be one of {PHOTOMETRIES}, got {photometry!r}")
    if not isinstance(camera, CameraModel):
        raise InputError(f"camera must be a CameraModel, got {type(camera).__name__}")
    amb = check.non_negative("ambient_frac", ambient_frac)
    l_fixed = math.nan
    if lunar_lambert_weight is not None:
        l_fixed = check.finite("lunar_lambert_weight", lunar_lambert_weight)
    hf = prepare_heightfield(dem)
    alb = _albedo_grid(albedo, hf.shape)
    sun = _unit(sun_dir_world, "sun_dir_world")
    hits = _workspace("hits", (camera.height, camera.width, 3), np.float32)
    dist = cast_ray_grid(
        hf,
        camera.ray_grid(),
        R_world_from_cam,
        p_cam_in_world,
        boxes=_camera_tile_boxes(camera),
        hits_out=hits,
        out=_workspace("dist", camera.shape, np.float64),
    )
    origin = np.asarray(p_cam_in_world, dtype=np.float64)
    if cast_shadows and sun[2] > 0.0:
        key = ("shadow_ceiling", *np.round(sun, 12).tolist())
        ceiling = hf.cached(key, lambda: shadow_ceiling(hf, sun))
    else:
        ceiling = np.zeros((1, 1), dtype=np.float32)  # shape tells the kernel: no shadows
    geo = np.array([hf.x0, hf.y0, hf.dx, hf.dy], dtype=np.float64)
    table = _l_table()
    out = np.empty(camera.shape, dtype=np.float32)
    _shade(
        dist,
        hits,
        origin,
        hf.heights,
        alb,
        ceiling,
        geo,
        sun,
        photometry == "lunar_lambert",
        l_fixed,
        table,
        amb,
        float(miss_value),
        out,
    )
    return out


# ---------------------------------------------------------------------- imager


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sanitise(src: NDArray[np.float32], dst: NDArray[np.float32]) -> float:
    """Copy with NaN and infinities set to 0; returns the minimum (to reject negatives)."""
    rows, cols = src.shape
    lowest = 0.0
    for v in range(rows):
        for u in range(cols):
            x = src[v, u]
            if not abs(x) < np.inf:
                x = np.float32(0.0)
            lowest = min(lowest, x)
            dst[v, u] = x
    return lowest


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _digitise(
    radiance: NDArray[np.float32],
    exposure: float,
    prnu: NDArray[np.float32],
    dsnu: NDArray[np.float32],
    rng: np.random.Generator,
    read_e: float,
    full_well: float,
    max_dn: int,
    dn: NDArray[np.uint16],
) -> None:
    """Electrons with shot and read noise, plus DSNU, clipped and quantised, in one pass.

    The noise is drawn here, pixel by pixel in C order, from ``rng`` itself (numba runs
    NumPy's own samplers on the generator's state).
    """
    rows, cols = radiance.shape
    with_prnu = prnu.shape[0] == rows
    with_dsnu = dsnu.shape[0] == rows
    read2 = read_e * read_e
    scale = max_dn / full_well
    for v in range(rows):
        for u in range(cols):
            s = np.float64(radiance[v, u]) * exposure
            if with_prnu:
                s = max(s * prnu[v, u], 0.0)  # a (wildly) negative gain collects nothing
            z = rng.standard_normal()
            if s < _POISSON_BELOW_E:
                e = rng.poisson(s) + read_e * z
            else:
                # One Gaussian carries shot and read noise together.
                e = s + math.sqrt(s + read2) * z
            if with_dsnu:
                e += dsnu[v, u]
            e = min(max(e, 0.0), full_well)
            dn[v, u] = np.uint16(math.floor(e * scale + 0.5))


@dataclass(frozen=True)
class FixedPatterns:
    """A camera's fixed-pattern noise, drawn once.

    Attributes
    ----------
    prnu_gain : ndarray of shape (rows, cols), float32
        Per-pixel gain, mean 1 (photo-response non-uniformity).
    dsnu_e : ndarray of shape (rows, cols), float32
        Per-pixel dark-signal offset in electrons, mean 0 (dark-signal non-uniformity; the
        mean dark level is taken as subtracted).
    """

    prnu_gain: NDArray[np.float32]
    dsnu_e: NDArray[np.float32]

    def __post_init__(self) -> None:
        if self.prnu_gain.ndim != 2 or self.prnu_gain.shape != self.dsnu_e.shape:
            raise InputError(
                "prnu_gain and dsnu_e must be 2-D images of one shape, got "
                f"{self.prnu_gain.shape} and {self.dsnu_e.shape}"
            )
        for name in ("prnu_gain", "dsnu_e"):
            arr = getattr(self, name)
            object.__setattr__(self, name, np.ascontiguousarray(arr, dtype=np.float32))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        r, c = self.prnu_gain.shape
        return int(r), int(c)


@dataclass(frozen=True)
class ImagerModel:
    """Sensor and optics of the camera, for :func:`expose`.

    Parameters
    ----------
    full_well_e : float
        Full-well capacity, electrons; the ADC spans 0 … full well.
    read_noise_e : float
        Read noise, electrons RMS.
    prnu_frac : float
        PRNU, relative gain RMS.
    dsnu_e : float
        DSNU, electrons RMS.
    bits : int
        ADC resolution (1–16); images are stored as uint16.
    psf_sigma_px : float
        Gaussian optics PSF sigma in pixels (0 = no blur).
    target_mean_frac : float
        Auto-exposure target: mean signal as a fraction of full well.
    """

    full_well_e: float = 20000.0
    read_noise_e: float = 5.0
    prnu_frac: float = 0.01
    dsnu_e: float = 2.0
    bits: int = 12
    psf_sigma_px: float = 0.7
    target_mean_frac: float = 0.35

    def __post_init__(self) -> None:
        for name in ("full_well_e", "target_mean_frac"):
            check.positive(name, getattr(self, name))
        for name in ("read_noise_e", "prnu_frac", "dsnu_e", "psf_sigma_px"):
            check.non_negative(name, getattr(self, name))
        if self.target_mean_frac >= 1.0:
            raise InputError(f"target_mean_frac must be below 1, got {self.target_mean_frac!r}")
        if isinstance(self.bits, bool) or int(self.bits) != self.bits or not 1 <= self.bits <= 16:
            raise InputError(f"bits must be an integer in 1..16, got {self.bits!r}")

    @property
    def max_dn(self) -> int:
        """Largest digital number, ``2**bits - 1``."""
        return (1 << int(self.bits)) - 1

    @property
    def gain_e_per_dn(self) -> float:
        """Electrons per digital number."""
        return float(self.full_well_e) / self.max_dn

    def fixed_patterns(self, shape: tuple[int, int], rng: np.random.Generator) -> FixedPatterns:
        """Draw the PRNU and DSNU patterns of one camera.

        Parameters
        ----------
        shape : (rows, cols)
            Image shape.
        rng : numpy.random.Generator
            The camera's own generator (draw once, keep the result).

        Returns
        -------
        FixedPatterns
        """
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        rows, cols = (int(x) for x in shape)
        if rows <= 0 or cols <= 0:
            raise InputError(f"shape must be positive (rows, cols), got {shape!r}")
        prnu = rng.standard_normal((rows, cols), dtype=np.float32)
        prnu *= np.float32(self.prnu_frac)
        prnu += np.float32(1.0)
        dsnu = rng.standard_normal((rows, cols), dtype=np.float32)
        dsnu *= np.float32(self.dsnu_e)
        return FixedPatterns(prnu_gain=prnu, dsnu_e=dsnu)


def expose(
    radiance: ArrayLike,
    imager: ImagerModel,
    patterns: FixedPatterns | None,
    rng: np.random.Generator,
    exposure: float | None = None,
) -> tuple[NDArray[np.uint16], float]:
    """Turn a radiance image into the digital numbers the sensor reads out.

    ``e = shot(blur(radiance) × exposure × prnu) + dsnu + read``, clipped to
    [0, full well], then ``DN = round(e / full_well × (2**bits - 1))``.

    Parameters
    ----------
    radiance : array_like of shape (rows, cols)
        Radiance factor, e.g. from :func:`render_radiance`; NaN counts as 0.
    imager : ImagerModel
        Sensor and optics.
    patterns : FixedPatterns or None
        The camera's fixed patterns (:meth:`ImagerModel.fixed_patterns`); None for none.
    rng : numpy.random.Generator
        Source of the temporal noise of this frame.
    exposure : float, optional
        Electrons per unit radiance. By default chosen so that the mean signal is
        ``target_mean_frac`` of full well.

    Returns
    -------
    image : ndarray of shape (rows, cols), uint16
        Digital numbers in ``0 … 2**bits - 1``.
    exposure : float
        The exposure used, electrons per unit radiance.
    """
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    rad = np.asarray(radiance)
    if rad.ndim != 2 or rad.size == 0:
        raise InputError(f"radiance must be a non-empty 2-D image, got shape {rad.shape}")
    if patterns is not None and patterns.shape != rad.shape:
        raise InputError(f"patterns have shape {patterns.shape}, the radiance image {rad.shape}")
    shape = (int(rad.shape[0]), int(rad.shape[1]))
    img = _workspace("expose_in", shape, np.float32)
    lowest = _sanitise(np.ascontiguousarray(rad, dtype=np.float32), img)
    if lowest < 0.0:
        raise InputError(f"radiance must be non-negative, got a minimum of {lowest}")
    if imager.psf_sigma_px > 0.0:
        blurred = _workspace("expose_blur", shape, np.float32)
        cv2.GaussianBlur(
            img, (0, 0), float(imager.psf_sigma_px), dst=blurred, borderType=cv2.BORDER_REFLECT
        )
        img = blurred
    if exposure is None:
        mean = float(cv2.mean(img)[0])
        if not mean > 0.0:
            raise InputError("cannot auto-expose a black radiance image (mean 0)")
        exposure = imager.target_mean_frac * imager.full_well_e / mean
    else:
        exposure = check.non_negative("exposure", exposure)
    if patterns is not None:
        prnu, dsnu = patterns.prnu_gain, patterns.dsnu_e
    else:
        prnu = dsnu = np.zeros((1, 1), dtype=np.float32)  # shape tells the kernel: none
    dn = np.empty(shape, dtype=np.uint16)
    _digitise(
        img,
        float(exposure),
        prnu,
        dsnu,
        rng,
        float(imager.read_noise_e),
        float(imager.full_well_e),
        imager.max_dn,
        dn,
    )
    return dn, float(exposure)
