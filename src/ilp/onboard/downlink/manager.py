"""The on-board side of the downlink: products into the store, memory, and each relay pass.

:class:`Downlink` is what the frame loop and the pass scheduler call. It owns no radio and no
clock: the caller gives the simulated (or real) UTC of every call, and runs the link itself
between :meth:`Downlink.plan` and :meth:`Downlink.end_pass`, handing the link's receipt
confirmations to :meth:`Downlink.on_confirmed`. So the same code flies in simulation (the
link over a simulated channel) and on the gondola (over the radio).

The life of a frame's products:

- at acquisition the raw frame (16-bit samples), its pose and its metadata go into the store
  (:meth:`add_frame`); nothing is compressed yet, because how much of each frame to keep is
  best decided with the pass in view;
- when the store passes its high-water mark, the least valuable raw frames are encoded with
  the full quality-layer ladder (a lossy decision, taken early only because memory forces
  it), and if that is not enough the planner's :func:`reduce_quality` picks the stored layers
  whose loss costs least: quality drops, no frame is lost (:meth:`relieve`);
- before a pass, every raw frame is encoded (the JPEG 2000 codestream with ``layers_bpp``
  quality layers and the pyramid's resolution levels, its tiles weighted by the frame's
  richness map), the planner shares the predicted bytes, and the chosen prefixes are queued
  (:meth:`plan`);
- the ground's confirmations mark the bytes confirmed and a product whose stored bytes are
  all on the ground is deleted (:meth:`on_confirmed`); what the pass did not deliver goes
  back to wait for the next (:meth:`end_pass`).

After a crash, :meth:`recover` puts back what an interrupted pass left queued; the store's
idempotent ``put`` makes replaying the frames harmless.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ilp import _validate as check
from ilp import codec
from ilp.errors import InputError
from ilp.onboard.downlink.planner import (
    Candidate,
    Plan,
    PlanConfig,
    plan_pass,
    reduce_quality,
)
from ilp.onboard.store import (
    ProductState,
    ProductStore,
    ProductSummary,
    StoreFull,
    UnknownProduct,
)

__all__ = ["Downlink", "DownlinkConfig", "PassWork", "Relief", "image_id"]

_LAYERED = ("image", "dem_tile")
#: Room kept for a frame's pose and metadata records, bytes.
_SMALL_BYTES = 4096
#: Lossy layers of a DEM tile before its last one, which meets the height bound (bits/cell).
_DEM_LAYERS_BPP = (0.25, 1.0)
#: Tile side of the region-of-interest coding: each tile's layers are weighted by its richness.
_ROI_TILE_PX = 256


def image_id(frame: int) -> str:
    """Store id of a frame's image."""
    return f"frame-{frame:05d}/image"


@dataclass(frozen=True)
class DownlinkConfig:
    """How products are encoded and how full the store may get.

    Parameters
    ----------
    layers_bpp : sequence of float
        Cumulative rate of each image quality layer, bits per pixel, increasing.
    levels : int
        Wavelet levels of the image codestreams: the pyramid's 1/2 … 1/2**levels.
    high_water : float
        Fraction of the store's capacity above which memory pressure is relieved.
    margin : float
        Fraction of each pass's predicted bytes the planner holds back.
    dem_error_bound_m : float
        Height error bound of the DEM tiles.
    roi : bool
        Weight each image's tiles by its richness map.
    compand : bool
        Square-root compand frames to 8 bits before encoding (:func:`ilp.codec.compand_sqrt`).
    """

    layers_bpp: Sequence[float] = (0.02, 0.05, 0.12, 0.3, 0.7, 1.5, 3.0)
    levels: int = 3
    high_water: float = 0.85
    margin: float = 0.15
    dem_error_bound_m: float = 0.5
    roi: bool = True
    compand: bool = True


@dataclass
class Relief:
    """What one :meth:`Downlink.relieve` did to get under the high-water mark."""

    encoded: int = 0
    truncated: int = 0
    layers_dropped: int = 0
    bytes_freed: int = 0
    still_over: bool = False


@dataclass
class PassWork:
    """A pass's plan and what the link is to deliver, in two phases.

    ``first`` holds the essentials and every planned base layer, ``then`` the refinements;
    each is a list of (product id, the prefix of its stored bytes to have on the ground), one
    entry per product. A product refined in this pass is in both, with a longer prefix in
    ``then``: the link delivers only the bytes past what the ground holds.
    """

    plan: Plan
    first: list[tuple[str, bytes]] = field(default_factory=list)
    then: list[tuple[str, bytes]] = field(default_factory=list)


def _seconds(utc: str) -> float:
    return datetime.fromisoformat(utc.replace("Z", "+00:00")).timestamp()


class Downlink:
    """Store, compress and plan the flight's products (see the module docstring).

    Parameters
    ----------
    store : ProductStore
        The open product store.
    config : DownlinkConfig, optional
    plan_config : PlanConfig, optional
        The planner's weights (its margin is ``config.margin``).
    """

    def __init__(
        self,
        store: ProductStore,
        config: DownlinkConfig | None = None,
        plan_config: PlanConfig | None = None,
    ) -> None:
        self.store = store
        self.config = config or DownlinkConfig()
        base = plan_config or PlanConfig()
        self.plan_config = PlanConfig(
            margin=self.config.margin,
            age_scale_s=base.age_scale_s,
            richness_floor=base.richness_floor,
            coverage_floor=base.coverage_floor,
        )
        #: Per product: ground cells covered and samples coded (from the puts of this run).
        self._cells: dict[str, tuple[int, ...]] = {}
        self._pixels: dict[str, int] = {}
        self._roi: dict[str, NDArray[np.float64]] = {}
        #: The planner's view of each product, with the summary it was made from.
        self._candidate_cache: dict[str, tuple[ProductSummary, Candidate]] = {}
        #: The prefix each product is to reach in the pass being flown.
        self._planned: dict[str, int] = {}
        #: Everything memory pressure did in this run.
        self.reliefs: list[Relief] = []
        self.peak_usage_bytes = store.usage()

    # ---------------------------------------------------------------- acquisition

    def add_frame(
        self,
        frame: int,
        utc: str,
        image: NDArray[np.uint16],
        *,
        bits: int,
        richness: float,
        pose: Mapping[str, Any],
        meta: Mapping[str, Any],
        cells: Sequence[int] = (),
        richness_map: NDArray[np.float64] | None = None,
    ) -> None:
        """Store a frame's raw image, its pose and its metadata (idempotent on replay).

        Parameters
        ----------
        frame : int
            Frame index.
        utc : str
            Acquisition time, ISO 8601 UTC.
        image : ndarray of shape (rows, cols), uint16
            The raw frame.
        bits : int
            Significant bits of the samples.
        richness : float
            The frame's scientific richness in [0, 1] (the planner's priority).
        pose, meta : mapping
            JSON-serialisable pose estimate and frame metadata.
        cells : sequence of int
            Coarse ground cells the frame covers, for the planner's coverage term.
        richness_map : ndarray, optional
            Per-tile (or per-pixel) richness weights for region-of-interest coding.
        """
        if image.ndim != 2 or image.dtype != np.uint16:
            raise InputError(
                f"frame {frame}: image must be a 2-D uint16 array, got {image.dtype} "
                f"of shape {image.shape}"
            )
        check.in_range(f"frame {frame}: richness", richness, 0, 1)
        pid = image_id(frame)
        self._cells[pid] = tuple(int(c) for c in cells)
        self._pixels[pid] = int(image.size)
        if richness_map is not None:
            self._roi[pid] = np.asarray(richness_map, float)
        # A replayed frame (a rerun after a crash) is already stored: nothing may change for it,
        # so neither its room nor the pressure it made is dealt with again.
        replay = self._has(pid)
        info = {"shape": list(image.shape), "dtype": "uint16", "bits": int(bits)}
        if not replay:
            need = image.nbytes + _SMALL_BYTES
            if self.store.free_bytes() < need:
                self.relieve(utc, need_bytes=need)
            if self.store.free_bytes() < need:
                # Even with every stored frame at its base layer there is no room for a raw
                # frame: this one is encoded at once, keeping as many layers as fit.
                self._put_encoded(pid, frame, utc, image, richness, {**info, **meta})
            else:
                self._put(pid, "image", image.tobytes(), frame, utc, richness, {**info, **meta})
        doc = json.dumps({"frame": frame, "utc": utc, **pose}, sort_keys=True).encode()
        self._put(f"frame-{frame:05d}/pose", "pose", doc, frame, utc, 1.0, {})
        doc = json.dumps({"frame": frame, "utc": utc, **meta}, sort_keys=True).encode()
        self._put(f"frame-{frame:05d}/meta", "metadata", doc, frame, utc, 1.0, {})
        if not replay:
            self.relieve(utc)

    def set_richness(
        self,
        frame: int,
        utc: str,
        richness: float,
        richness_map: NDArray[np.float64] | None = None,
    ) -> None:
        """The frame's science assessment: its richness replaces the priority it was stored
        with, and its map weights its tiles if the frame is not encoded yet (the store's
        ``prioritise`` event records the change; a replay changes nothing).

        Raises
        ------
        InputError
            The richness is not in [0, 1].
        UnknownProduct
            The frame is not in the store.
        """
        check.in_range(f"frame {frame}: richness", richness, 0, 1)
        pid = image_id(frame)
        rec = self.store.get(pid)
        if richness_map is not None and rec.state is ProductState.ACQUIRED:
            self._roi[pid] = np.asarray(richness_map, float)
        if rec.state is not ProductState.DELETED and rec.priority != richness:
            self.store.set_priority(pid, richness, t_utc=utc, op_key=f"{pid}/science")

    def _has(self, pid: str) -> bool:
        try:
            self.store.get(pid)
        except UnknownProduct:
            return False
        return True

    def _put_encoded(
        self,
        pid: str,
        frame: int,
        utc: str,
        image: NDArray[np.uint16],
        richness: float,
        meta: dict[str, Any],
    ) -> None:
        """Store a frame already encoded, cut to the layers the free space holds."""
        self._put_prefix(pid, "image", self._codestream(pid, image, meta), frame, utc,
                         richness, meta, "j2k", reserve=_SMALL_BYTES)  # fmt: skip

    def _put_prefix(
        self,
        pid: str,
        kind: str,
        cs: codec.Codestream,
        frame: int,
        utc: str,
        richness: float,
        meta: Mapping[str, Any],
        encoding: str,
        reserve: int = 0,
    ) -> None:
        """Put an encoded product with as many of its layers as the free space holds.

        ``reserve`` bytes are left free (a frame's pose and metadata follow its image).
        """
        room = self.store.free_bytes() - reserve
        fits = [k for k, end in enumerate(cs.layer_ends, start=1) if end <= room]
        if not fits:
            raise StoreFull(
                f"{pid}: the store has {self.store.free_bytes()} bytes free, less than the "
                f"base layer ({cs.layer_ends[0]} bytes), with every stored product already at "
                "its base layer"
            )
        keep = fits[-1]
        ends = list(cs.layer_ends[:keep])
        data = cs.data[: ends[-1]]
        info = {**meta, "layer_ends": ends, "layers_at_acquisition": keep,
                "layers_encoded": cs.n_layers}  # fmt: skip
        self.store.put(pid, kind, data, frame=frame, created_utc=utc, priority=richness,
                       meta=info)  # fmt: skip
        reason = "encoded at acquisition" if keep == cs.n_layers else "no room for every layer"
        self.store.encode(pid, data, ends, t_utc=utc, encoding=encoding, reason=reason)
        if keep < cs.n_layers:
            self.reliefs.append(Relief(encoded=1, layers_dropped=cs.n_layers - keep))

    def add_dem_tile(
        self,
        tile_id: str,
        utc: str,
        heights_m: NDArray[np.float32],
        *,
        frame: int,
        richness: float,
        meta: Mapping[str, Any],
        cells: Sequence[int] = (),
    ) -> None:
        """Store a DEM tile, encoded at once as 16-bit JPEG 2000 (idempotent on replay).

        Two lossy layers (0.25 and 1 bit per cell) come before the last, which holds the
        heights within ``dem_error_bound_m``; the bound is met once the whole tile is down.
        With no room for all of it, the tile keeps the layers that fit.
        """
        pid = f"dem/{tile_id}"
        self._cells[pid] = tuple(int(c) for c in cells)
        self._pixels[pid] = int(heights_m.size)
        if self._has(pid):
            return
        cs = codec.encode_dem(heights_m, self.config.dem_error_bound_m, layers_bpp=_DEM_LAYERS_BPP)
        need = cs.layer_ends[-1] + _SMALL_BYTES
        if self.store.free_bytes() < need:
            self.relieve(utc, need_bytes=need)
        self._put_prefix(pid, "dem_tile", cs, frame, utc, richness, meta, "j2k-dem")
        self.relieve(utc)

    def _put(
        self,
        pid: str,
        kind: str,
        data: bytes,
        frame: int,
        utc: str,
        priority: float,
        meta: Mapping[str, Any],
    ) -> ProductSummary:
        result = self.store.put(
            pid, kind, data, frame=frame, created_utc=utc, priority=priority, meta=meta
        )
        rec = result.record
        # Metadata and poses are final as they are: one layer, no codestream.
        if kind not in _LAYERED and rec.state is ProductState.ACQUIRED:
            rec = self.store.encode(pid, None, None, t_utc=utc, encoding="json")
        self.peak_usage_bytes = max(self.peak_usage_bytes, self.store.usage())
        return rec

    # ---------------------------------------------------------------- memory

    def _codestream(
        self, pid: str, image: NDArray[np.uint16], meta: Mapping[str, Any]
    ) -> codec.Codestream:
        """A frame's codestream: companded, the layer ladder, ROI tiles by its richness map."""
        bits = int(meta.get("bits", 16))
        info: dict[str, Any] = {"product": pid}
        samples: NDArray[np.uint8] | NDArray[np.uint16] = image
        if self.config.compand and bits > 8:
            samples = codec.compand_sqrt(image, bits)
            info |= {"compand": "sqrt", "bits": bits}
        weights = self._roi.get(pid) if self.config.roi else None
        roi = None
        if weights is not None:
            rows, cols = image.shape
            tiles = (-(-cols // _ROI_TILE_PX), -(-rows // _ROI_TILE_PX))
            roi = cv2.resize(weights.astype(np.float32), tiles, interpolation=cv2.INTER_AREA)
        return codec.encode(
            samples,
            layers_bpp=self.config.layers_bpp,
            levels=self.config.levels,
            roi=roi,
            tile_size=_ROI_TILE_PX,
            metadata=info,
        )

    def _encode(self, rec: ProductSummary, utc: str) -> None:
        """Encode a raw product: a frame with the full ladder; a DEM tile as it was put."""
        full = self.store.get(rec.product_id)
        payload = self.store.payload(rec.product_id)
        if rec.kind == "dem_tile":  # its codestream was put; a crash came before encode
            self.store.encode(
                rec.product_id, payload, full.meta["layer_ends"], t_utc=utc, encoding="j2k-dem"
            )
            return
        shape = tuple(full.meta["shape"])
        image = np.frombuffer(payload, np.uint16).reshape(shape)
        cs = self._codestream(rec.product_id, image, full.meta)
        end = cs.layer_ends[-1]
        self.store.encode(rec.product_id, cs.data[:end], cs.layer_ends, t_utc=utc)

    def _sweep(self, utc: str, reason: str = "confirmed by ground") -> int:
        """Delete every product whose stored bytes are all confirmed; returns how many."""
        done = [
            s for s in self.store.summaries([ProductState.CONFIRMED]) if s.confirmed_bytes >= s.size
        ]
        for s in done:
            self.store.delete(s.product_id, t_utc=utc, reason=reason)
        return len(done)

    def relieve(self, utc: str, need_bytes: int = 0) -> Relief:
        """Get the store under its high-water mark (and ``need_bytes`` free below capacity).

        Raw frames are encoded first (least valuable first), then the planner's
        :func:`reduce_quality` picks the layers to drop. Returns what it did; ``still_over``
        says the mark could not be reached with every frame kept at its base layer.
        """
        relief = Relief()
        cap = self.store.capacity_bytes
        limit = min(int(self.config.high_water * cap), cap - need_bytes)
        before = self.store.usage()
        if before <= limit:
            return relief
        now = _seconds(utc)
        raw = [s for s in self.store.summaries([ProductState.ACQUIRED]) if s.kind == "image"]
        raw.sort(key=lambda s: (s.priority, _seconds(s.created_utc), s.product_id))
        for rec in raw:
            if self.store.usage() <= limit:
                break
            self._encode(rec, utc)
            relief.encoded += 1
        over = self.store.usage() - limit
        if over > 0:
            cands = self._candidates(
                self.store.summaries(
                    [ProductState.ENCODED, ProductState.QUEUED, ProductState.CONFIRMED]
                )
            )
            keep = reduce_quality(cands, over, now, self.covered_cells(), self.plan_config)
            for pid, layers in sorted(keep.items()):
                held = self.store.get(pid).n_layers
                self.store.truncate_layers(pid, layers, t_utc=utc)
                relief.truncated += 1
                relief.layers_dropped += held - layers
            # A cut down to what the ground already holds leaves a product to delete.
            self._sweep(utc, reason="confirmed by ground; refinements dropped")
        relief.bytes_freed = before - self.store.usage()
        relief.still_over = self.store.usage() > limit
        self.reliefs.append(relief)
        return relief

    # ---------------------------------------------------------------- passes

    def _candidates(self, rows: Sequence[ProductSummary]) -> list[Candidate]:
        """The planner's view of the stored, encoded products.

        A product's candidate is kept while its summary is the same object (the store keeps
        unchanged summaries as they are), so a pass over 10,000 products only builds those that
        changed since the last.
        """
        out = []
        cache = self._candidate_cache
        for s in rows:
            if s.state is ProductState.ACQUIRED:
                continue  # not encoded yet: no layers to plan (plan encodes them first)
            hit = cache.get(s.product_id)
            if hit is not None and hit[0] is s:
                out.append(hit[1])
                continue
            layered = s.kind in _LAYERED
            c = Candidate(
                s.product_id,
                s.kind,
                _seconds(s.created_utc),
                s.layer_ends or (s.size,),
                confirmed_bytes=s.confirmed_bytes,
                richness=min(max(s.priority, 0.0), 1.0),
                pixels=self._pixels.get(s.product_id, 0) if layered else 0,
                cells=self._cells.get(s.product_id, ()),
            )
            cache[s.product_id] = (s, c)
            out.append(c)
        return out

    def covered_cells(self) -> set[int]:
        """Ground cells of which the ground holds at least a base layer."""
        out: set[int] = set()
        for s in self.store.summaries():
            if s.kind in _LAYERED and s.layer_ends and s.confirmed_bytes >= s.layer_ends[0]:
                out.update(self._cells.get(s.product_id, ()))
        return out

    def pending(self) -> list[ProductSummary]:
        """Products not yet all on the ground."""
        return [
            s
            for s in self.store.summaries()
            if s.state is not ProductState.DELETED and s.confirmed_bytes < s.size
        ]

    def plan(self, utc: str, budget_bytes: int) -> PassWork:
        """Plan a pass of ``budget_bytes`` predicted bytes and queue what it will carry.

        Compression waited for the pass: the raw frames are encoded now, so the planner
        shares the bytes over the real layer sizes.
        """
        now = _seconds(utc)
        for s in self.store.summaries([ProductState.ACQUIRED]):
            self._encode(s, utc)
        rows = self.pending()
        plan = plan_pass(
            self._candidates(rows), budget_bytes, now, self.covered_cells(), self.plan_config
        )
        work = PassWork(plan)
        final: dict[str, int] = {}
        for item in plan.items:
            rec = self.store.get(item.product_id)
            layers = min(item.layers, rec.n_layers)
            end = rec.layer_ends[layers - 1] if rec.layer_ends else rec.size
            if end <= rec.confirmed_bytes:
                continue
            final[item.product_id] = max(final.get(item.product_id, 0), end)
            phase = work.then if item.tier == "refine" else work.first
            phase.append((item.product_id, self.store.payload(item.product_id, end)))
        for pid, end in final.items():
            self.store.queue(pid, t_utc=utc, n_bytes=end)
        self._planned = final
        self.peak_usage_bytes = max(self.peak_usage_bytes, self.store.usage())
        return work

    def offered_size(self, product_id: str) -> int:
        """The size the link announces for a product: its codestream as encoded.

        It never changes, even when memory pressure later cuts layers off the stored copy
        (the ground would refuse a product whose announced size changed).
        """
        rec = self.store.get(product_id)
        return rec.size + rec.bytes_dropped

    def on_confirmed(self, product_id: str, n_bytes: int, sha256: str, utc: str) -> None:
        """The ground holds the first ``n_bytes`` (digest ``sha256``); delete when complete.

        Raises
        ------
        DigestMismatch
            The digest is not that of the stored prefix (nothing is marked).
        """
        rec = self.store.get(product_id)
        if n_bytes > rec.sent_bytes or rec.state is ProductState.QUEUED:
            # (Bytes the ground held from an earlier pass count as sent in this one.)
            self.store.mark_sent(product_id, n_bytes, t_utc=utc)
        rec = self.store.confirm(product_id, n_bytes, sha256, t_utc=utc)
        if rec.confirmed_bytes >= rec.size:
            self.store.delete(product_id, t_utc=utc)
        elif rec.confirmed_bytes < self._planned.get(product_id, 0):
            # Its base layer is down and the pass still carries its refinement.
            self.store.queue(
                product_id, t_utc=utc, n_bytes=self._planned[product_id], reason="refining"
            )

    def end_pass(self, utc: str, transmitted: Mapping[str, int]) -> None:
        """Record what the link transmitted and put back what it did not deliver."""
        for pid, n in sorted(transmitted.items()):
            rec = self.store.get(pid)
            if rec.state in (ProductState.QUEUED, ProductState.SENT) and n > rec.sent_bytes:
                self.store.mark_sent(pid, min(n, rec.queued_bytes or rec.size), t_utc=utc)
        for s in self.store.summaries([ProductState.QUEUED]):
            self.store.unqueue(s.product_id, t_utc=utc)
        self._planned = {}
        # The pass's deletions (and the raw frames encoded for it) give their pages back to
        # the file system: without it the file keeps the high-water mark of the raw frames.
        self.store.reclaim()

    def recover(self, utc: str) -> int:
        """After a crash: take back what an interrupted pass left queued; returns how many."""
        rows = self.store.summaries([ProductState.QUEUED])
        for s in rows:
            self.store.unqueue(s.product_id, t_utc=utc, reason="recovered after restart")
        # A crash between a confirmation and its deletion.
        self._sweep(utc, reason="confirmed by ground (recovered after restart)")
        return len(rows)
