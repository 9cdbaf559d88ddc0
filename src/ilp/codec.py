"""Progressive JPEG 2000 for the on-board store: quality layers, byte budgets, ROI, DEM tiles.

Each product is encoded once, by OpenJPEG (through Pillow), into a codestream whose quality
layers form a ladder (e.g. a geometric bits-per-pixel ladder up to lossless). The codestream is
rewritten so that every quality layer sits in its own tile-part(s), in layer order (LRCP
progression). A prefix of the codestream that ends at a layer boundary, followed by an EOC
marker, is then a valid JPEG 2000 codestream holding the first layers: the downlink planner
chooses how many layers each product gets from :attr:`Codestream.layer_sizes`, and
:meth:`Codestream.truncate` cuts it.

Region of interest: a richness (weight) map splits the image into tiles; each tile is encoded
with its layer rates scaled by its weight, and the tile-parts are interleaved layer by layer
across the tiles, so any layer prefix gives every tile its base layer first and rich tiles get
more bytes at the same total size.

DEM tiles: float heights are quantised to uint16 with a step of at most twice the stated error
bound, encoded reversibly (5/3 wavelet, last layer lossless), and the offset, step, bound and
nodata mask travel in COM markers of the codestream, so :func:`decode_dem` gives heights back
with ``|decoded - original| <= error_bound_m`` on every valid cell.

The marker-level rewriting (tile-part split, splice and truncation) is written here by hand:
neither Pillow nor OpenJPEG can split an encoded tile into per-layer tile-parts, interleave the
tiles of separate encodes or cut a codestream at a packet boundary.
"""

from __future__ import annotations

import base64
import io
import itertools
import json
import math
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PIL import Image, ImageFile

from ilp import _validate as check
from ilp.errors import InputError

__all__ = [
    "JP2_OVERHEAD_BYTES",
    "Codestream",
    "compand_sqrt",
    "decode",
    "decode_dem",
    "decode_frame",
    "encode",
    "encode_dem",
    "encode_to_budget",
    "expand_sqrt",
    "psnr",
    "read_metadata",
    "to_jp2",
]

# Marker codes (ISO/IEC 15444-1, annex A).
_SOC, _SOT, _SOD, _EOC = 0xFF4F, 0xFF90, 0xFF93, 0xFFD9
_SIZ, _COD, _QCD, _COM, _PLT = 0xFF51, 0xFF52, 0xFF5C, 0xFF64, 0xFF58
_EOC_BYTES = b"\xff\xd9"
_SOT_LEN = 12  # SOT marker segment including the marker
_META_PREFIX = b"ilp-meta:"
_COM_CHUNK = 65000
_JP2_SIGNATURE = b"\x00\x00\x00\x0cjP  \r\n\x87\n"
_MAX_LAYERS = 64

#: Bytes :func:`to_jp2` adds around a codestream (signature, ftyp, jp2h, jp2c box header).
JP2_OVERHEAD_BYTES = 85


# --------------------------------------------------------------------------------------------
# The codestream type


@dataclass(frozen=True)
class Codestream:
    """A layered JPEG 2000 codestream and where each of its quality layers ends.

    Attributes
    ----------
    data : bytes
        The whole codestream (raw J2K, ending with EOC).
    layer_ends : tuple of int
        ``layer_ends[k]`` is the byte offset in ``data`` where quality layer ``k`` ends:
        ``data[:layer_ends[k]] + EOC`` is a valid codestream holding layers ``0 .. k``.
    shape : tuple of int
        Image shape (rows, cols).
    bit_depth : int
        Sample precision written in the codestream (8 or 16).
    levels : int
        Wavelet decomposition levels; decoding with ``reduce=r`` (``r <= levels``) gives the
        ``1 / 2**r`` pyramid level.
    tile_size : tuple of int or None
        Tile (rows, cols) when the codestream is tiled (ROI encodes), None for one tile.
    reversible : bool
        True for the reversible 5/3 wavelet (lossless when every layer is kept).
    metadata : dict
        The JSON metadata carried in the codestream's COM markers (empty when there is none).
    """

    data: bytes
    layer_ends: tuple[int, ...]
    shape: tuple[int, int]
    bit_depth: int
    levels: int
    tile_size: tuple[int, int] | None = None
    reversible: bool = False
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def n_layers(self) -> int:
        """Number of quality layers."""
        return len(self.layer_ends)

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        """Bytes of the valid codestream that holds layers ``0 .. k`` (EOC included)."""
        return tuple(end + 2 for end in self.layer_ends)

    def truncate(self, layers: int) -> bytes:
        """The codestream cut after its first ``layers`` quality layers.

        Parameters
        ----------
        layers : int
            How many layers to keep, ``1 <= layers <= n_layers``.

        Returns
        -------
        bytes
            A valid raw J2K codestream of ``layer_sizes[layers - 1]`` bytes.
        """
        check.integer("layers", layers)
        if not 1 <= layers <= self.n_layers:
            raise InputError(f"layers must be in 1..{self.n_layers}, got {layers}")
        end = self.layer_ends[layers - 1]
        if end + 2 == len(self.data):
            return self.data
        return self.data[:end] + _EOC_BYTES

    def truncate_to(self, nbytes: int) -> bytes:
        """The largest layer prefix of the codestream that fits in ``nbytes``.

        Raises
        ------
        InputError
            If even the first layer does not fit.
        """
        fitting = [k for k, size in enumerate(self.layer_sizes, start=1) if size <= nbytes]
        if not fitting:
            raise InputError(
                f"budget {nbytes} bytes is smaller than the first quality layer "
                f"({self.layer_sizes[0]} bytes)"
            )
        return self.truncate(fitting[-1])


# --------------------------------------------------------------------------------------------
# Marker-level parsing and writing


@dataclass
class _TilePart:
    tile: int
    part: int
    n_parts: int
    packets: list[int]  # packet lengths in codestream order (from PLT)
    body: bytes  # everything between SOD and the end of the tile-part


@dataclass
class _Parsed:
    main: list[tuple[int, bytes]]  # main-header segments (marker, segment bytes incl. marker)
    parts: list[_TilePart]
    n_comp: int
    n_layers: int
    progression: int


def _u16(data: bytes, pos: int, what: str) -> int:
    if pos + 2 > len(data):
        raise InputError(f"corrupt JPEG 2000 codestream: truncated {what} at byte {pos}")
    return int(struct.unpack_from(">H", data, pos)[0])


def _plt_lengths(payload: bytes) -> list[int]:
    lengths, value = [], 0
    for byte in payload:
        value = (value << 7) | (byte & 0x7F)
        if not byte & 0x80:
            lengths.append(value)
            value = 0
    if value:
        raise InputError("corrupt JPEG 2000 codestream: PLT marker ends inside a length")
    return lengths


def _plt_segments(lengths: Sequence[int]) -> bytes:
    """PLT marker segments (as many as needed) listing ``lengths``."""
    coded: list[bytes] = []
    for n in lengths:
        groups = [n & 0x7F]
        n >>= 7
        while n:
            groups.append(0x80 | (n & 0x7F))
            n >>= 7
        coded.append(bytes(reversed(groups)))
    out: list[bytes] = []
    chunk: list[bytes] = []
    size = index = 0
    for c in coded:
        if size + len(c) > 65000:
            out.append(struct.pack(">HHB", _PLT, 3 + size, index) + b"".join(chunk))
            chunk, size, index = [], 0, index + 1
        chunk.append(c)
        size += len(c)
    if chunk or not out:
        out.append(struct.pack(">HHB", _PLT, 3 + size, index) + b"".join(chunk))
    return b"".join(out)


def _tile_part(tile: int, part: int, packets: Sequence[int], body: bytes) -> bytes:
    """One tile-part (SOT, PLT, SOD, body); TNsot = 0 so a layer prefix stays consistent."""
    plt = _plt_segments(packets) if packets else b""
    psot = _SOT_LEN + len(plt) + 2 + len(body)
    sot = struct.pack(">HHHIBB", _SOT, 10, tile, psot, part, 0)
    return sot + plt + struct.pack(">H", _SOD) + body


def _parse(data: bytes) -> _Parsed:
    """Split a raw J2K codestream into its main header and tile-parts (PLT required)."""
    if len(data) < 4 or _u16(data, 0, "SOC") != _SOC:
        raise InputError("not a JPEG 2000 codestream: it does not start with SOC (FF4F)")
    pos, main = 2, []
    siz = cod = None
    while True:
        marker = _u16(data, pos, "marker")
        if marker == _SOT:
            break
        if marker >> 8 != 0xFF:
            raise InputError(f"corrupt JPEG 2000 codestream: no marker at byte {pos}")
        length = _u16(data, pos + 2, "marker length")
        seg = data[pos : pos + 2 + length]
        if len(seg) != 2 + length:
            raise InputError(f"corrupt JPEG 2000 codestream: marker {marker:04X} cut short")
        if marker == _SIZ:
            siz = seg
        elif marker == _COD:
            cod = seg
        main.append((marker, seg))
        pos += 2 + length
    if siz is None or cod is None or len(siz) < 41 or len(cod) < 12:
        raise InputError("corrupt JPEG 2000 codestream: main header lacks SIZ or COD")
    n_comp = struct.unpack_from(">H", siz, 38)[0]
    progression, n_layers = cod[5], struct.unpack_from(">H", cod, 6)[0]
    parts = []
    while True:
        marker = _u16(data, pos, "marker")
        if marker == _EOC:
            break
        if marker != _SOT:
            raise InputError(f"corrupt JPEG 2000 codestream: expected SOT at byte {pos}")
        if pos + _SOT_LEN > len(data):
            raise InputError(f"corrupt JPEG 2000 codestream: SOT cut short at byte {pos}")
        _, _, tile, psot, part, n_parts = struct.unpack_from(">HHHIBB", data, pos)
        end = pos + psot if psot else len(data) - 2
        if (psot and psot < _SOT_LEN + 2) or end > len(data):
            raise InputError(f"corrupt JPEG 2000 codestream: bad tile-part length at byte {pos}")
        q, packets = pos + _SOT_LEN, []
        while True:
            m = _u16(data, q, "tile-part marker")
            if m == _SOD:
                q += 2
                break
            length = _u16(data, q + 2, "marker length")
            if m == _PLT:
                packets += _plt_lengths(data[q + 5 : q + 2 + length])
            elif m != _COM:
                raise InputError(f"unsupported marker {m:04X} in a tile-part header at byte {q}")
            q += 2 + length
        body = data[q:end]
        if not packets and body:
            raise InputError(
                f"JPEG 2000 tile {tile} part {part} has no PLT marker: only codestreams with "
                "packet lengths (as ilp.codec writes them) can be cut or rewritten"
            )
        if sum(packets) != len(body):
            raise InputError(
                f"corrupt JPEG 2000 codestream: the packet lengths of tile {tile} part {part} "
                f"add up to {sum(packets)} bytes, its body has {len(body)}"
            )
        parts.append(_TilePart(tile, part, n_parts, packets, body))
        pos = end
    return _Parsed(main, parts, n_comp, n_layers, progression)


def _com_segments(meta: dict[str, Any]) -> bytes:
    text = json.dumps(meta, separators=(",", ":"), sort_keys=True).encode()
    out = []
    for i in range(0, max(len(text), 1), _COM_CHUNK):
        payload = _META_PREFIX + text[i : i + _COM_CHUNK]
        out.append(struct.pack(">HHH", _COM, 4 + len(payload), 1) + payload)
    return b"".join(out)


def _meta_from_main(main: Sequence[tuple[int, bytes]]) -> dict[str, Any]:
    chunks = [seg[6:] for m, seg in main if m == _COM and seg[6:].startswith(_META_PREFIX)]
    if not chunks:
        return {}
    text = b"".join(c[len(_META_PREFIX) :] for c in chunks)
    try:
        meta = json.loads(text)
    except ValueError as exc:
        raise InputError(f"corrupt ILP metadata in the codestream's COM markers: {exc}") from exc
    if not isinstance(meta, dict):
        raise InputError("corrupt ILP metadata in the codestream's COM markers: not an object")
    return meta


def _split_layers(part: _TilePart, n_layers: int, what: str) -> list[tuple[list[int], bytes]]:
    """Packets and bytes of each layer of an LRCP tile-part holding every layer."""
    if len(part.packets) % n_layers:
        raise InputError(f"{what}: {len(part.packets)} packets do not split into {n_layers} layers")
    per = len(part.packets) // n_layers
    out, offset = [], 0
    for k in range(n_layers):
        lengths = part.packets[k * per : (k + 1) * per]
        size = sum(lengths)
        out.append((lengths, part.body[offset : offset + size]))
        offset += size
    return out


# --------------------------------------------------------------------------------------------
# Input checks


def _check_image(image: ArrayLike, name: str = "image") -> NDArray[np.uint8 | np.uint16]:
    arr = np.asarray(image)
    if arr.ndim != 2:
        raise InputError(f"{name} must be a 2-D (rows, cols) grey image, got shape {arr.shape}")
    if arr.dtype not in (np.uint8, np.uint16):
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise InputError(f"{name} has NaN or infinite samples; use encode_dem for heights")
        raise InputError(f"{name} must be uint8 or uint16, got dtype {arr.dtype}")
    if min(arr.shape) < 1:
        raise InputError(f"{name} is empty (shape {arr.shape})")
    return np.ascontiguousarray(arr)


def _check_levels(levels: int, shape: tuple[int, int]) -> int:
    """Wavelet levels: an integer in 0..10 that the image (or tile) is large enough for."""
    check.integer("levels", levels)
    if not 0 <= levels <= 10:
        raise InputError(f"levels must be in 0..10, got {levels}")
    if min(shape) < 2**levels:
        raise InputError(
            f"levels={levels} needs an image (or tile) of at least {2**levels} px a side, "
            f"got shape {shape}"
        )
    return int(levels)


def _check_ladder(values: Sequence[float], name: str) -> list[float]:
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a sequence of numbers, got {values!r}") from exc
    if any(not math.isfinite(v) or v <= 0 for v in out):
        raise InputError(f"{name} must be positive and finite, got {out}")
    if any(b <= a for a, b in itertools.pairwise(out)):
        raise InputError(f"{name} must increase from layer to layer, got {out}")
    return out


def _tile_weights(
    roi: ArrayLike, shape: tuple[int, int], tile: int, floor: float
) -> NDArray[np.float64]:
    """Per-tile weights in (floor, 1] from a per-pixel or per-tile richness map."""
    w = np.asarray(roi, dtype=np.float64)
    grid = (-(-shape[0] // tile), -(-shape[1] // tile))
    if w.shape == shape:
        padded = np.full((grid[0] * tile, grid[1] * tile), np.nan)
        padded[: shape[0], : shape[1]] = w
        w = np.nanmean(padded.reshape(grid[0], tile, grid[1], tile), axis=(1, 3))
    elif w.shape != grid:
        raise InputError(
            f"roi must have the image's shape {shape} or one weight per {tile}-px tile "
            f"{grid}, got shape {w.shape}"
        )
    if not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
        raise InputError("roi weights must be finite, non-negative and not all zero")
    return floor + (1.0 - floor) * w / w.max()


# --------------------------------------------------------------------------------------------
# Encoding


def _openjpeg(
    arr: NDArray[Any],
    rates: Sequence[float],
    levels: int,
    reversible: bool,
    codeblock: int,
) -> bytes:
    buf = io.BytesIO()
    options: dict[str, Any] = {
        "codeblock_size": (codeblock, codeblock),
        "no_jp2": True,
        "plt": True,
        "progression": "LRCP",
        "num_resolutions": levels + 1,
        "irreversible": not reversible,
        "quality_mode": "rates",
        "quality_layers": list(rates),
    }
    try:
        Image.fromarray(arr).save(buf, format="JPEG2000", **options)
    except (OSError, ValueError) as exc:
        raise InputError(f"OpenJPEG could not encode the image: {exc}") from exc
    return buf.getvalue()


def _rates(raw_bytes: float, targets: Sequence[float], lossless_top: bool) -> list[float]:
    # OpenJPEG's "rates" are compression ratios against the raw sample size; a last ratio of 0
    # keeps every coding pass. A ratio must exceed 1 to act as a limit.
    rates = [max(raw_bytes / max(t, 1.0), 1.0001) for t in targets]
    return [*rates, 0.0] if lossless_top else rates


def _build(
    main_header: bytes, layers_by_tile: Sequence[Sequence[tuple[list[int], bytes]]]
) -> tuple[bytes, tuple[int, ...]]:
    """Codestream with tile-parts ordered layer by layer across tiles, and its layer ends."""
    chunks, ends, pos = [main_header], [], len(main_header)
    n_layers = len(layers_by_tile[0])
    for k in range(n_layers):
        for t, layers in enumerate(layers_by_tile):
            packets, body = layers[k]
            tp = _tile_part(t, k, packets, body)
            chunks.append(tp)
            pos += len(tp)
        ends.append(pos)
    chunks.append(_EOC_BYTES)
    return b"".join(chunks), tuple(ends)


def _main_header(parsed: _Parsed, siz: bytes | None, meta: dict[str, Any]) -> bytes:
    segs = [b"\xff\x4f"]
    for marker, seg in parsed.main:
        if marker == _COM:
            continue  # OpenJPEG's "Created by" comment; ours is added below
        segs.append(siz if (marker == _SIZ and siz is not None) else seg)
    if meta:
        segs.append(_com_segments(meta))
    return b"".join(segs)


def _siz_tiled(siz: bytes, shape: tuple[int, int], tile: int) -> bytes:
    """A per-tile SIZ rewritten for the whole image cut into ``tile``-px tiles at (0, 0)."""
    head = siz[:6]
    return head + struct.pack(">8I", shape[1], shape[0], 0, 0, tile, tile, 0, 0) + siz[38:]


def _encode_targets(
    arr: NDArray[Any],
    targets: Sequence[float],
    levels: int,
    reversible: bool,
    lossless_top: bool,
    weights: NDArray[np.float64] | None,
    tile: int,
    meta: dict[str, Any],
    codeblock: int = 64,
) -> Codestream:
    """Encode with cumulative layer byte ``targets`` (for the whole image)."""
    rows, cols = arr.shape
    prec = 8 * arr.itemsize
    n_layers = len(targets) + int(lossless_top)
    if n_layers > _MAX_LAYERS:
        raise InputError(f"at most {_MAX_LAYERS} quality layers, asked for {n_layers}")
    if n_layers < 1:
        raise InputError("no quality layer: give layers_bpp / layer_bytes or lossless_top")
    if weights is None:
        data = _openjpeg(
            arr,
            _rates(rows * cols * prec / 8, targets, lossless_top),
            levels,
            reversible,
            codeblock,
        )
        parsed = _parse(data)
        _check_openjpeg_output(parsed, n_layers)
        layers = _split_layers(parsed.parts[0], n_layers, "OpenJPEG output")
        main = _main_header(parsed, None, meta)
        out, ends = _build(main, [layers])
        return Codestream(out, ends, (rows, cols), prec, levels, None, reversible, dict(meta))
    share = weights * _tile_areas(arr.shape, tile)
    share = share / share.sum()
    layers_by_tile, main = [], b""
    first: _Parsed | None = None
    for (r, c), s in np.ndenumerate(share):
        block = np.ascontiguousarray(arr[r * tile : (r + 1) * tile, c * tile : (c + 1) * tile])
        raw = block.size * prec / 8
        data = _openjpeg(
            block,
            _rates(raw, [t * s for t in targets], lossless_top),
            levels,
            reversible,
            codeblock,
        )
        parsed = _parse(data)
        _check_openjpeg_output(parsed, n_layers)
        if first is None:
            first = parsed
            siz = next(seg for m, seg in parsed.main if m == _SIZ)
            main = _main_header(parsed, _siz_tiled(siz, (rows, cols), tile), meta)
        else:
            # Every tile must share the coding style and quantisation of the main header.
            same = [seg for m, seg in parsed.main if m not in (_SIZ, _COM)]
            if same != [seg for m, seg in first.main if m not in (_SIZ, _COM)]:
                raise InputError(f"tile ({r}, {c}) was coded with another COD/QCD")
        layers_by_tile.append(_split_layers(parsed.parts[0], n_layers, f"tile ({r}, {c})"))
    out, ends = _build(main, layers_by_tile)
    return Codestream(out, ends, (rows, cols), prec, levels, (tile, tile), reversible, dict(meta))


def _check_openjpeg_output(parsed: _Parsed, n_layers: int) -> None:
    """OpenJPEG must have written one LRCP tile-part of one component with every layer."""
    if (len(parsed.parts), parsed.progression, parsed.n_comp, parsed.n_layers) != (
        1,
        0,
        1,
        n_layers,
    ):
        raise RuntimeError(
            f"unexpected OpenJPEG output: {len(parsed.parts)} tile-parts, progression "
            f"{parsed.progression}, {parsed.n_comp} components, {parsed.n_layers} layers"
        )


def _tile_areas(shape: tuple[int, int], tile: int) -> NDArray[np.float64]:
    rows = np.minimum(tile, shape[0] - tile * np.arange(-(-shape[0] // tile)))
    cols = np.minimum(tile, shape[1] - tile * np.arange(-(-shape[1] // tile)))
    return np.outer(rows, cols).astype(np.float64)


def _prepare(
    image: ArrayLike,
    levels: int,
    roi: ArrayLike | None,
    tile_size: int,
    roi_floor: float,
) -> tuple[NDArray[Any], int, NDArray[np.float64] | None]:
    arr = _check_image(image)
    if roi is None:
        return arr, _check_levels(levels, arr.shape), None
    check.integer("tile_size", tile_size)
    if tile_size < 32 or tile_size & (tile_size - 1):
        raise InputError(f"tile_size must be a power of two >= 32, got {tile_size}")
    check.in_range("roi_floor", roi_floor, 0, 1, low_open=True)
    lv = _check_levels(levels, (min(tile_size, arr.shape[0]), min(tile_size, arr.shape[1])))
    # Edge tiles must also hold 2**levels px a side.
    for n in arr.shape:
        if n % tile_size and n % tile_size < 2**lv:
            raise InputError(
                f"an edge tile of {n % tile_size} px (image {arr.shape}, tile {tile_size}) is "
                f"smaller than 2**levels = {2**lv}"
            )
    return arr, lv, _tile_weights(roi, arr.shape, tile_size, roi_floor)


def encode(
    image: ArrayLike,
    *,
    layers_bpp: Sequence[float] | None = None,
    layer_bytes: Sequence[float] | None = None,
    levels: int = 5,
    roi: ArrayLike | None = None,
    tile_size: int = 256,
    roi_floor: float = 0.1,
    reversible: bool = False,
    lossless_top: bool = False,
    metadata: dict[str, Any] | None = None,
) -> Codestream:
    """Encode a grey image once into a layered, truncatable JPEG 2000 codestream.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), uint8 or uint16
        The image; uint16 is written with 16-bit precision (12-bit data fits as is).
    layers_bpp : sequence of float, optional
        Cumulative size of each quality layer in bits per pixel, increasing.
    layer_bytes : sequence of float, optional
        Cumulative size of each quality layer in bytes, increasing (instead of ``layers_bpp``).
        OpenJPEG's rate control keeps each layer at or a little under its target; use
        :func:`encode_to_budget` for an exact size.
    levels : int
        Wavelet decomposition levels (pyramid levels 1/2 .. 1/2**levels).
    roi : ndarray, optional
        Richness weights (>= 0), of the image's shape or one per tile. Tiles of
        ``tile_size`` px get layer bytes in proportion to ``area * weight``.
    tile_size : int
        Tile side for the ROI path (a power of two; its origins are multiples of 2**levels).
    roi_floor : float
        Weight of the poorest tile relative to the richest, in (0, 1]: every tile keeps at
        least this share so none is starved.
    reversible : bool
        Reversible 5/3 wavelet (lossless with ``lossless_top``) instead of the 9/7.
    lossless_top : bool
        Add a last layer holding every coding pass (lossless with ``reversible=True``).
    metadata : dict, optional
        JSON-serialisable metadata written into COM markers.

    Returns
    -------
    Codestream
        The codestream and the byte offset where each layer ends.
    """
    arr, lv, weights = _prepare(image, levels, roi, tile_size, roi_floor)
    if (layers_bpp is None) == (layer_bytes is None) and not (
        lossless_top and layers_bpp is None and layer_bytes is None
    ):
        raise InputError("give exactly one of layers_bpp and layer_bytes")
    if layers_bpp is not None:
        targets = [b * arr.size / 8 for b in _check_ladder(layers_bpp, "layers_bpp")]
    elif layer_bytes is not None:
        targets = _check_ladder(layer_bytes, "layer_bytes")
    else:
        targets = []
    meta = _check_meta(metadata)
    return _encode_targets(arr, targets, lv, reversible, lossless_top, weights, tile_size, meta)


def _check_meta(metadata: dict[str, Any] | None) -> dict[str, Any]:
    if metadata is None:
        return {}
    try:
        json.dumps(metadata)
    except (TypeError, ValueError) as exc:
        raise InputError(f"metadata must be JSON-serialisable: {exc}") from exc
    return dict(metadata)


def _fit_last_layer(cs: Codestream, nbytes: int) -> Codestream | None:
    """Empty packets of the last layer until the codestream fits in ``nbytes``.

    A packet of the last layer can be replaced by an empty packet (one zero byte) on its own:
    no later packet depends on its tag-tree state. The packets kept are the subset whose bytes
    come closest to the room left (an exact subset-sum over the packets, as bit sets).
    """
    parsed = _parse(cs.data)
    n_tiles = len(parsed.parts) // cs.n_layers
    last = parsed.parts[-n_tiles:]
    head_end = cs.layer_ends[-2] if cs.n_layers > 1 else _main_end(cs.data)

    def size(keeps: Sequence[Sequence[bool]]) -> int:
        return head_end + 2 + sum(len(_rebuild(tp, k)) for tp, k in zip(last, keeps, strict=True))

    keeps = [[False] * len(tp.packets) for tp in last]
    room = nbytes - size(keeps)
    if room < 0:
        return None
    items = [(t, p) for t, tp in enumerate(last) for p in range(len(tp.packets))]
    weights = [last[t].packets[p] - 1 for t, p in items]
    full = (1 << (room + 1)) - 1
    reach, history = 1, []
    for w in weights:
        history.append(reach)
        reach = (reach | (reach << w)) & full
    total = reach.bit_length() - 1  # the largest reachable sum <= room
    for i in range(len(items) - 1, -1, -1):
        if not (history[i] >> total) & 1:  # not reachable without item i: take it
            t, p = items[i]
            keeps[t][p] = True
            total -= weights[i]
    # The PLT varint lengths may have grown: drop the last kept packets until it fits.
    while size(keeps) > nbytes:
        t, p = next((t, p) for t, p in reversed(items) if keeps[t][p])
        keeps[t][p] = False
    data = cs.data[:head_end] + b"".join(
        _rebuild(tp, keep) for tp, keep in zip(last, keeps, strict=True)
    )
    ends = (*cs.layer_ends[:-1], len(data))
    return Codestream(
        data + _EOC_BYTES,
        ends,
        cs.shape,
        cs.bit_depth,
        cs.levels,
        cs.tile_size,
        cs.reversible,
        cs.metadata,
    )


def _rebuild(tp: _TilePart, keep: Sequence[bool]) -> bytes:
    """The tile-part with the packets not kept replaced by empty packets."""
    lengths, chunks, offset = [], [], 0
    for n, k in zip(tp.packets, keep, strict=True):
        if k:
            lengths.append(n)
            chunks.append(tp.body[offset : offset + n])
        else:
            lengths.append(1)
            chunks.append(b"\x00")
        offset += n
    return _tile_part(tp.tile, tp.part, lengths, b"".join(chunks))


def _main_end(data: bytes) -> int:
    return data.index(struct.pack(">H", _SOT) + b"\x00\x0a")


def encode_to_budget(
    image: ArrayLike,
    nbytes: int,
    *,
    n_layers: int = 5,
    ladder_ratio: float = 2.0,
    levels: int = 5,
    roi: ArrayLike | None = None,
    tile_size: int = 256,
    roi_floor: float = 0.1,
    reversible: bool = False,
    metadata: dict[str, Any] | None = None,
    iterations: int = 4,
) -> Codestream:
    """Encode an image into at most ``nbytes`` and at least 99 % of it.

    The layers form a geometric ladder ending at the budget (layer ``k`` of ``n`` aims at
    ``nbytes / ladder_ratio**(n - 1 - k)``). OpenJPEG's rate control is run again with the
    targets scaled by ``nbytes / size`` (secant on the size) up to ``iterations`` times; if no
    encode lands in [0.99, 1] of the budget, the smallest encode over it is cut at a packet
    boundary inside its last layer.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), uint8 or uint16
        The image.
    nbytes : int
        The byte budget of the whole codestream (headers and EOC included).
    n_layers, ladder_ratio : int, float
        The quality-layer ladder.
    levels, roi, tile_size, roi_floor, reversible, metadata
        As in :func:`encode`.
    iterations : int
        Most encodes to try before cutting.

    Returns
    -------
    Codestream
        Its ``len(data)`` is ``<= nbytes`` (and the layer offsets, for later truncation). An
        image that codes completely in fewer bytes gives that smaller codestream.

    Raises
    ------
    InputError
        If ``nbytes`` cannot hold the headers and the first layer, or on bad input.
    """
    arr, lv, weights = _prepare(image, levels, roi, tile_size, roi_floor)
    check.positive_int("nbytes", nbytes)
    if isinstance(n_layers, bool) or not 1 <= n_layers <= _MAX_LAYERS:
        raise InputError(f"n_layers must be in 1..{_MAX_LAYERS}, got {n_layers!r}")
    if not ladder_ratio > 1.0:
        raise InputError(f"ladder_ratio must be > 1, got {ladder_ratio}")
    meta = _check_meta(metadata)
    n_tiles = 1 if weights is None else weights.size
    # Main header (~150 B + metadata) and, per tile and layer, SOT + PLT + SOD + empty packets.
    floor = 160 + len(_com_segments(meta)) + n_tiles * n_layers * (20 + 2 * (lv + 1))
    if nbytes < floor:
        raise InputError(
            f"budget {nbytes} bytes is smaller than the codestream headers "
            f"(~{floor} bytes for {n_tiles} tile(s) and {n_layers} layer(s))"
        )
    ladder = np.asarray([ladder_ratio ** -(n_layers - 1 - k) for k in range(n_layers)])
    best: Codestream | None = None
    # 64-px code-blocks code best; 32-px ones have finer truncation points, tried only when
    # OpenJPEG's rate control cannot land within 1 % of the budget with the larger blocks.
    for codeblock in (64, 32):
        cs = _search_budget(
            arr, nbytes, ladder, lv, reversible, weights, tile_size, meta, codeblock, iterations
        )
        if cs is not None and (best is None or len(cs.data) > len(best.data)):
            best = cs
        if best is not None and len(best.data) >= 0.99 * nbytes:
            break
    if best is None:
        raise InputError(f"could not encode the image into {nbytes} bytes")
    return best


def _search_budget(
    arr: NDArray[Any],
    nbytes: int,
    ladder: NDArray[np.float64],
    lv: int,
    reversible: bool,
    weights: NDArray[np.float64] | None,
    tile_size: int,
    meta: dict[str, Any],
    codeblock: int,
    iterations: int,
) -> Codestream | None:
    """Largest encode <= nbytes found by rate iteration, then by emptying last-layer packets."""

    def run(targets: Sequence[float]) -> Codestream:
        return _encode_targets(
            arr, targets, lv, reversible, False, weights, tile_size, meta, codeblock
        )

    scale, best, over = 1.0, None, None
    history: list[tuple[float, int]] = []
    for _ in range(max(1, iterations)):
        cs = run(list(ladder * nbytes * scale))
        size = len(cs.data)
        history.append((scale, size))
        if size <= nbytes and (best is None or size > len(best.data)):
            best = cs
        if size > nbytes and (over is None or size < len(over.data)):
            over = cs
        if nbytes * 0.99 <= size <= nbytes:
            return cs
        scale = _next_scale(history, nbytes)
    if over is not None:
        # One more encode whose extra last layer is the thin increment between the best
        # encode under the budget and the smallest over it; then empty packets of it to fit.
        under_scale = _scale_of(history, best)
        over_scale = _scale_of(history, over)
        if under_scale is None or under_scale >= over_scale:
            targets = list(ladder * nbytes * over_scale)
        else:
            targets = [*(ladder * nbytes * under_scale), nbytes * over_scale]
        # The smallest encode over the budget, with packets of its own last layer emptied,
        # is the other candidate: it saves the thin layer's tile-part headers.
        for fit in (_fit_last_layer(run(targets), nbytes), _fit_last_layer(over, nbytes)):
            if fit is not None and (best is None or len(fit.data) > len(best.data)):
                best = fit
    return best


def _scale_of(history: Sequence[tuple[float, int]], cs: Codestream | None) -> Any:
    if cs is None:
        return None
    return next(s for s, n in history if n == len(cs.data))


def _next_scale(history: Sequence[tuple[float, int]], nbytes: int) -> float:
    """Next target scale: secant through the two last (scale, size) points, else a ratio."""
    aim = nbytes * 0.997
    (s1, n1) = history[-1]
    if len(history) >= 2:
        s0, n0 = history[-2]
        if n1 != n0 and s1 != s0:
            s = s1 + (aim - n1) * (s1 - s0) / (n1 - n0)
            if s > 0:
                return s
    return s1 * aim / max(n1, 1)


# --------------------------------------------------------------------------------------------
# Decoding


def _as_codestream_bytes(data: bytes | bytearray | memoryview) -> bytes:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise InputError(f"data must be bytes, got {type(data).__name__}")
    raw = bytes(data)
    if raw.startswith(_JP2_SIGNATURE):
        pos = 0
        while pos + 8 <= len(raw):
            length, kind = struct.unpack_from(">I4s", raw, pos)
            head = 8
            if length == 1:
                length, head = struct.unpack_from(">Q", raw, pos + 8)[0], 16
            elif length == 0:
                length = len(raw) - pos
            if kind == b"jp2c":
                return raw[pos + head : pos + length]
            if length < head:
                break
            pos += length
        raise InputError("corrupt JP2 file: no contiguous codestream (jp2c) box")
    if not raw.startswith(b"\xff\x4f\xff\x51"):
        raise InputError("not a JPEG 2000 codestream or JP2 file (no SOC/SIZ or JP2 signature)")
    return raw


def decode(
    data: bytes, *, reduce: int = 0, layers: int | None = None
) -> NDArray[np.uint8 | np.uint16]:
    """Decode a JPEG 2000 codestream (raw J2K or JP2) with OpenJPEG through Pillow.

    Parameters
    ----------
    data : bytes
        The codestream, possibly a layer prefix from :meth:`Codestream.truncate`.
    reduce : int
        Discard this many resolution levels: the result is the ``1 / 2**reduce`` level.
    layers : int, optional
        Decode only the first ``layers`` quality layers (all when None).

    Returns
    -------
    ndarray of shape (ceil(rows / 2**reduce), ceil(cols / 2**reduce))
        uint8 or uint16 samples.
    """
    raw = _as_codestream_bytes(data)
    check.count("reduce", reduce)
    if layers is not None:
        check.positive_int("layers", layers)
    parsed = _parse_main_only(raw)
    if reduce > parsed:
        raise InputError(f"reduce={reduce} exceeds the codestream's {parsed} levels")
    try:
        with Image.open(io.BytesIO(raw), formats=["JPEG2000"]) as im:
            # Pillow 13 passes ``layers`` to OpenJPEG only together with ``reduce`` and rounds
            # the reduced size; the decoder arguments and the ceil size are set here instead.
            tile = im.tile[0]
            args = tuple(tile.args) if isinstance(tile.args, tuple) else ()
            if len(args) != 5:
                raise InputError("corrupt JPEG 2000 codestream: Pillow did not open it")
            cols, rows = (-(-n // 2**reduce) for n in im.size)
            im._size = (cols, rows)
            im.tile = [
                ImageFile._Tile(
                    tile.codec_name,
                    (0, 0, cols, rows),
                    tile.offset,
                    (args[0], int(reduce), int(layers or 0), args[3], args[4]),
                )
            ]
            im.load()
            out = np.asarray(im)
    except (OSError, ValueError, SyntaxError) as exc:
        raise InputError(f"corrupt JPEG 2000 codestream: {exc}") from exc
    if out.dtype not in (np.uint8, np.uint16):
        out = out.astype(np.uint16)
    return out


def _compand_lut(bits: int) -> NDArray[np.uint8]:
    if isinstance(bits, bool) or not isinstance(bits, int | np.integer) or not 9 <= bits <= 16:
        raise InputError(f"bits must be an integer in 9..16 to compand to 8 bits, got {bits!r}")
    top = float(2**bits - 1)
    dn = np.arange(2**bits, dtype=np.float64)
    return np.round(255.0 * np.sqrt(dn / top)).astype(np.uint8)


def compand_sqrt(image: ArrayLike, bits: int) -> NDArray[np.uint8]:
    """Square-root companding of ``bits``-bit samples to 8 bits (before encoding).

    ``code = round(255 sqrt(DN / DN_max))``. For a shot-noise-limited sensor the step this
    leaves at every level is a fixed fraction of the photon noise there (about a third of
    it at 12 bits), so the bits it drops are noise; it is the 12-to-8-bit look-up table of
    the Mars cameras (MER Pancam, HiRISE). It also makes the encoder code fewer bit-planes.

    Parameters
    ----------
    image : ndarray of uint16
        Samples below ``2**bits``.
    bits : int
        Significant bits of the samples (9 to 16).
    """
    lut = _compand_lut(bits)
    arr = np.asarray(image)
    if arr.dtype != np.uint16:
        raise InputError(f"image must be uint16 to compand, got {arr.dtype}")
    if arr.size and int(arr.max()) >= 2**bits:
        raise InputError(f"image has samples of {int(arr.max())}, beyond {bits} bits")
    return lut[arr]


def expand_sqrt(codes: ArrayLike, bits: int) -> NDArray[np.uint16]:
    """Inverse of :func:`compand_sqrt`: each code back to the mean DN of its bin."""
    lut = _compand_lut(bits)
    mean = np.bincount(lut, weights=np.arange(lut.size), minlength=256)
    count = np.bincount(lut, minlength=256)
    back = np.round(mean / np.maximum(count, 1)).astype(np.uint16)
    arr = np.asarray(codes)
    if arr.dtype != np.uint8:
        raise InputError(f"companded codes must be uint8, got {arr.dtype}")
    return back[arr]


def decode_frame(
    data: bytes, *, reduce: int = 0, layers: int | None = None
) -> NDArray[np.uint8 | np.uint16]:
    """:func:`decode`, then undo the companding the codestream's metadata declares.

    A frame encoded from :func:`compand_sqrt` codes carries ``{"compand": "sqrt", "bits":
    B}``; it comes back as uint16 DN. Other codestreams come back as :func:`decode` gives
    them. A prefix without its final EOC marker is accepted (the marker is added).
    """
    raw = _as_codestream_bytes(data) if data[-2:] == _EOC_BYTES else bytes(data) + _EOC_BYTES
    out = decode(raw, reduce=reduce, layers=layers)
    meta = read_metadata(raw)
    if meta.get("compand") == "sqrt":
        return expand_sqrt(out.astype(np.uint8), int(meta["bits"]))
    return out


def _parse_main_only(raw: bytes) -> int:
    """Decomposition levels from the COD marker (checks the main header on the way)."""
    pos = 2
    while pos + 4 <= len(raw):
        marker, length = struct.unpack_from(">HH", raw, pos)
        if marker == _COD and pos + 12 <= len(raw):
            return int(raw[pos + 11])
        if marker in (_SOT, _EOC) or marker >> 8 != 0xFF:
            break
        pos += 2 + length
    raise InputError("corrupt JPEG 2000 codestream: no COD marker in the main header")


def read_metadata(data: bytes) -> dict[str, Any]:
    """The ILP JSON metadata carried in a codestream's COM markers (empty if none)."""
    raw = _as_codestream_bytes(data)
    pos, main = 2, []
    while pos + 4 <= len(raw):
        marker, length = struct.unpack_from(">HH", raw, pos)
        if marker in (_SOT, _EOC) or marker >> 8 != 0xFF:
            break
        main.append((marker, raw[pos : pos + 2 + length]))
        pos += 2 + length
    return _meta_from_main(main)


def to_jp2(codestream: bytes) -> bytes:
    """Wrap a raw J2K codestream (grey, one component) in a minimal JP2 file.

    The boxes (signature, ftyp, jp2h with ihdr and a greyscale colr, jp2c) are written here
    because Pillow only writes JP2 around codestreams it encodes itself.
    """
    raw = _as_codestream_bytes(codestream)
    if len(raw) < 42:
        raise InputError("corrupt JPEG 2000 codestream: SIZ cut short")
    xsiz, ysiz, x0, y0 = struct.unpack_from(">4I", raw, 8)
    n_comp = struct.unpack_from(">H", raw, 40)[0]
    bpc = raw[42]
    if n_comp != 1:
        raise InputError(f"to_jp2 wraps grey codestreams, this one has {n_comp} components")

    def box(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", 8 + len(payload)) + kind + payload

    ihdr = box(b"ihdr", struct.pack(">IIHBBBB", ysiz - y0, xsiz - x0, 1, bpc, 7, 0, 0))
    colr = box(b"colr", struct.pack(">BBBI", 1, 0, 0, 17))
    ftyp = box(b"ftyp", b"jp2 " + struct.pack(">I", 0) + b"jp2 ")
    return _JP2_SIGNATURE + ftyp + box(b"jp2h", ihdr + colr) + box(b"jp2c", raw)


def psnr(a: ArrayLike, b: ArrayLike, peak: float) -> float:
    """Peak signal-to-noise ratio in dB (inf when the arrays are equal).

    Parameters
    ----------
    a, b : ndarray
        Arrays of the same shape.
    peak : float
        The peak signal value (e.g. 255, or 4095 for 12-bit data).
    """
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise InputError(f"psnr needs arrays of one shape, got {x.shape} and {y.shape}")
    check.positive("peak", peak, allow_inf=True)
    mse = float(np.mean((x - y) ** 2))
    return math.inf if mse == 0 else 10.0 * math.log10(peak**2 / mse)


# --------------------------------------------------------------------------------------------
# DEM tiles


def encode_dem(
    heights_m: ArrayLike,
    error_bound_m: float,
    *,
    layers_bpp: Sequence[float] = (),
    levels: int = 5,
) -> Codestream:
    """Encode float heights so that the full decode is within ``error_bound_m`` everywhere.

    Heights are quantised to uint16 codes ``round((h - offset_m) / step_m)`` with
    ``step_m < 2 * error_bound_m``, and coded reversibly (5/3 wavelet) with a last lossless
    layer above the optional lossy ``layers_bpp`` ladder. NaN cells (no data) travel as a
    zlib-packed mask in the metadata; they are filled with the nearest valid code first so the
    hole costs few bytes. The metadata (offset, step, bound, mask) is JSON in COM markers.

    Parameters
    ----------
    heights_m : ndarray of shape (rows, cols), float
        Heights in metres; NaN marks no data.
    error_bound_m : float
        The largest allowed ``|decoded - original|`` on valid cells, in metres.
    layers_bpp : sequence of float
        Optional lossy layers below the lossless one (the bound holds for the whole stream).
    levels : int
        Wavelet decomposition levels.

    Raises
    ------
    InputError
        If the heights are not 2-D float, all NaN, infinite, or span more than 65535 steps.
    """
    h = np.asarray(heights_m)
    if h.ndim != 2 or h.dtype.kind != "f":
        raise InputError(f"heights_m must be a 2-D float array, got {h.dtype} {h.shape}")
    bound = check.positive("error_bound_m", error_bound_m)
    h = h.astype(np.float64)
    valid = ~np.isnan(h)
    if not valid.any():
        raise InputError("heights_m has no valid (non-NaN) cell")
    if np.isinf(h[valid]).any():
        raise InputError("heights_m has infinite values")
    lo, hi = float(h[valid].min()), float(h[valid].max())
    step = 2.0 * bound * (1.0 - 1e-9)
    n_codes = math.floor((hi - lo) / step + 0.5) + 1
    if n_codes > 65536:
        raise InputError(
            f"heights span {hi - lo:.3f} m: {n_codes} steps of {step:.6g} m exceed 16 bits; "
            f"use error_bound_m >= {(hi - lo) / (2 * 65535):.6g}"
        )
    codes = np.zeros(h.shape, dtype=np.uint16)
    codes[valid] = np.rint((h[valid] - lo) / step).astype(np.uint16)
    meta: dict[str, Any] = {
        "kind": "ilp.dem",
        "offset_m": lo,
        "scale_m": step,
        "error_bound_m": bound,
        "nodata": None,
    }
    if not valid.all():
        from scipy import ndimage

        idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
        codes = codes[tuple(idx)]
        packed = zlib.compress(np.packbits(~valid).tobytes(), 9)
        meta["nodata"] = {"mask": base64.b64encode(packed).decode("ascii")}
    ladder = list(layers_bpp)
    return encode(
        codes,
        layers_bpp=ladder or None,
        levels=levels,
        reversible=True,
        lossless_top=True,
        metadata=meta,
    )


def decode_dem(data: bytes, *, layers: int | None = None) -> NDArray[np.float64]:
    """Heights (metres, NaN for no data) from a codestream written by :func:`encode_dem`.

    Parameters
    ----------
    data : bytes
        The codestream (or a layer prefix of it: then the bound no longer holds).
    layers : int, optional
        Decode only the first layers.

    Returns
    -------
    ndarray of shape (rows, cols), float64
    """
    meta = read_metadata(data)
    if meta.get("kind") != "ilp.dem":
        raise InputError("not an ILP DEM codestream (no 'ilp.dem' metadata in COM markers)")
    try:
        offset, scale = float(meta["offset_m"]), float(meta["scale_m"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"corrupt ILP DEM metadata: {exc}") from exc
    codes = decode(data, layers=layers)
    heights = offset + codes.astype(np.float64) * scale
    nodata = meta.get("nodata")
    if nodata:
        try:
            bits = np.frombuffer(zlib.decompress(base64.b64decode(nodata["mask"])), np.uint8)
            mask = np.unpackbits(bits, count=heights.size).reshape(heights.shape).astype(bool)
        except (KeyError, TypeError, ValueError, zlib.error) as exc:
            raise InputError(f"corrupt ILP DEM nodata mask: {exc}") from exc
        heights[mask] = np.nan
    return heights
