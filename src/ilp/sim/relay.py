"""The relay truth: the passes that really happen, the channel, and the ground that receives.

In a simulated flight the gondola predicts its relay passes from the orbiters' elements over
the track it expects to fly and plans each from that prediction (``ilp.onboard.downlink``).
What the pass really gives is the simulator's: :class:`Relay` computes the pass over the
balloon's true position, plays it over the simulated :class:`~ilp.sim.channel.Channel` (bit
errors, drop-outs, a pass cut short) with the link protocol, and keeps the ground's received
products in ``RUN_DIR/ground/`` (the ground's :class:`~ilp.ground.receiver.Receiver` persists
them, so a rerun resumes them).

Each finished pass is appended to ``RUN_DIR/downlink/passes.jsonl`` (flushed and synced before
the next step), which is also how a rerun on the same folder knows which passes are done.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
from affine import Affine

from ilp import orbit
from ilp.dem import Dem
from ilp.errors import InputError
from ilp.ground.receiver import Receiver, ReceiverConfig
from ilp.messages import Feed
from ilp.onboard.downlink.manager import Downlink
from ilp.onboard.downlink.sender import Sender, SenderConfig, WorkItem
from ilp.onboard.science.assess import Assessment, RichnessModel, assess
from ilp.onboard.telemetry import pass_ended, pass_started, store_occupancy
from ilp.orbit import drift_track, ellipsoid_height_m
from ilp.scenario import Scenario
from ilp.sim.channel import Channel, ChannelConfig
from ilp.sim.link_pass import LinkChannel, PassReport, PassWindow, run_pass
from ilp.streams import stream

# drift_track and ellipsoid_height_m live in ilp.orbit (the shell's comms timeline uses them
# too); they are named here as before.
__all__ = [
    "FlightDownlink",
    "PassRecord",
    "Relay",
    "audit_run",
    "drift_track",
    "ellipsoid_height_m",
    "footprint_cells",
]


@dataclass(frozen=True)
class PassRecord:
    """One pass of the flight as it happened (a line of ``downlink/passes.jsonl``)."""

    key: str
    orbiter: str
    aos: str
    los: str
    max_elevation_deg: float | None
    predicted_bytes: int
    true_bytes: int
    planned_bytes: int
    planned_products: int
    waiting_bases: int
    goodput_bytes: int
    confirmed: int
    #: The channel ended the link before the pass's planned end (whether or not work was left).
    cut_short: bool
    #: The work list of the pass was all delivered and confirmed.
    completed: bool
    efficiency: float
    retransmitted_bytes: int
    rejected: dict[str, int]
    frames_corrupt: int
    frames_lost: int
    store_bytes_after: int

    def as_dict(self) -> dict[str, Any]:
        """The record as JSON-ready values."""
        return dict(self.__dict__)


class _OnePassEnd:
    """The channel with the pass's real end fixed once, for the pass's second phase."""

    def __init__(self, channel: Channel, end_s: float) -> None:
        self.channel, self.end_s = channel, end_s

    def begin_pass(self, start_s: float, end_s: float) -> float:
        return min(self.end_s, end_s)

    def transmit(self, frame: bytes, t_s: float, duration_s: float, direction: Any) -> Any:
        return self.channel.transmit(frame, t_s, duration_s, direction)


def _pass_key(p: orbit.Pass) -> str:
    return f"{p.orbiter}@{p.aos.strftime('%Y-%m-%dT%H:%M:%S')}"


def _parse(utc: str) -> datetime:
    return datetime.fromisoformat(utc.replace("Z", "+00:00"))


def _iso(t: datetime) -> str:
    return t.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


class Relay:
    """The simulated relay: pass truth, channel, link and the ground's receiver.

    Parameters
    ----------
    scenario : Scenario
        Its ``comms`` section gives the passes, ``downlink.link`` the channel.
    run_dir : Path
        The run folder (``ground/`` and ``downlink/`` are made there).
    seed : int
        The run's root seed; the channel's stream is derived from it and from the number of
        passes already flown in the folder (a rerun draws a fresh one after them).
    epoch : datetime
        The flight's t = 0 (scenario start time): link times are seconds from it.
    """

    def __init__(self, scenario: Scenario, run_dir: Path, seed: int, epoch: datetime) -> None:
        spec = scenario.downlink.link
        self.comms = scenario.comms  # the scenario loader made its file paths absolute
        self.epoch = epoch
        self.log_path = run_dir / "downlink" / "passes.jsonl"
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.records: list[PassRecord] = self._read_log()
        rng = stream(seed, "relay-channel", len(self.records))
        self.channel = Channel(
            ChannelConfig(
                ber=spec.bit_error_rate,
                mean_good_s=3600.0 / spec.dropouts_per_hour if spec.dropouts_per_hour else math.inf,
                mean_dropout_s=spec.dropout_mean_s,
                cut_probability=spec.cut_probability,
            ),
            rng,
        )
        # Both ends hold the scenario's pre-shared key: every frame is tagged and checked.
        self.key = spec.auth_key
        self.receiver = Receiver(
            run_dir / "ground",
            ReceiverConfig(max_payload_bytes=max(4096, spec.frame_payload_bytes)),
            key=self.key,
        )
        self.payload_bytes = spec.frame_payload_bytes

    def _read_log(self) -> list[PassRecord]:
        """The passes finished by earlier runs on this folder (a torn last line is dropped)."""
        if not self.log_path.exists():
            return []
        out = []
        for line in self.log_path.read_text().splitlines():
            try:
                out.append(PassRecord(**json.loads(line)))
            except (json.JSONDecodeError, TypeError):
                break  # a line cut by a crash: that pass is run again
        return out

    @property
    def done(self) -> set[str]:
        """Keys of the passes already flown in this folder."""
        return {r.key for r in self.records}

    def predict(self, site: orbit.Site, start: datetime, end: datetime) -> list[orbit.Pass]:
        """The passes over ``site`` in ``[start, end]`` (the on-board prediction)."""
        return orbit.comms_passes(self.comms, site, start, end)

    def same_pass(self, scheduled: orbit.Pass, site: orbit.Site) -> orbit.Pass | None:
        """The scheduled pass as seen from ``site`` (None if it does not happen there)."""
        if self.comms.orbiters is None:
            return scheduled  # scenario-defined windows do not depend on where the balloon is
        pad = timedelta(minutes=20)
        found = orbit.comms_passes(self.comms, site, scheduled.aos - pad, scheduled.los + pad)
        same = [p for p in found if p.orbiter == scheduled.orbiter]
        if not same:
            return None
        return min(same, key=lambda p: abs((p.aos - scheduled.aos).total_seconds()))

    def fly_pass(
        self,
        downlink: Downlink,
        scheduled: orbit.Pass,
        predicted: orbit.Pass | None,
        true_site: tuple[float, float, float],
        status: Callable[[str], None] | None = None,
        feeds: tuple[Feed, Feed] | None = None,
    ) -> PassRecord:
        """Plan a scheduled pass on board from its latest prediction, then play the true pass.

        ``scheduled`` is the pass as forecast before the flight (its key); ``predicted`` the
        same pass predicted again at its AOS from the on-board position estimate (None: the
        gondola expects nothing and plans nothing); ``true_site`` where the balloon really is.
        ``feeds`` (the gondola's, the ground's) take the pass's telemetry: its start and end
        and the store's occupancy after it from the gondola, each product the pass delivered
        from the ground's receiver.
        """
        aos_utc = _iso(scheduled.aos)
        budget = 0 if predicted is None else predicted.bytes
        work = downlink.plan(aos_utc, budget)
        key = _pass_key(scheduled)
        if feeds is not None:
            feeds[0].publish(
                pass_started(
                    work, pass_key=key, orbiter=scheduled.orbiter, aos_utc=scheduled.aos,
                    los_utc=scheduled.los, t_s=self._t_s(scheduled.aos), seq=feeds[0].seq,
                )
            )  # fmt: skip
        truth = self.same_pass(scheduled, true_site)
        reports: list[PassReport] = []
        transmitted: dict[str, int] = {}
        confirmed = 0
        link_cut = False
        unsent = False  # planned work the pass did not deliver (cut, refused, no time)

        def confirmed_cb(pid: str, n: int, sha: str) -> None:
            nonlocal confirmed
            # The confirmation's time: the link's clock at the end of the current pass.
            downlink.on_confirmed(pid, n, sha, los_utc)
            confirmed += 1

        los_utc = _iso(scheduled.los if truth is None else truth.los)
        if truth is not None and truth.duration_s > 0:
            t0 = (truth.aos - self.epoch).total_seconds()
            t1 = (truth.los - self.epoch).total_seconds()
            rate = truth.profile_rate_bps
            edges = truth.profile_t_s + t0

            def rate_bps(t: float) -> float:
                k = int(np.searchsorted(edges, t, side="right")) - 1
                return max(float(rate[min(max(k, 0), rate.size - 1)]), 1.0)

            sender = Sender(
                SenderConfig(payload_bytes=self.payload_bytes),
                key=self.key,
                on_confirmed=confirmed_cb,
            )
            channel: LinkChannel = self.channel
            start = t0
            for phase in (work.first, work.then):
                if not phase:
                    continue
                if start >= t1:
                    unsent = True  # the pass ended before this phase could start
                    break
                items = [WorkItem.of(pid, data, downlink.offered_size(pid)) for pid, data in phase]
                sender.set_work(items)
                report = run_pass(sender, self.receiver, channel, PassWindow(start, t1, rate_bps))
                reports.append(report)
                link_cut = link_cut or report.link_end_s < t1 - 1e-6
                channel = _OnePassEnd(self.channel, report.link_end_s)
                start = report.end_s
                for pid, data in phase:
                    # (The ground's held bytes of the product: at most the prefix offered.)
                    held = sender.held_bytes(pid)
                    if held:
                        transmitted[pid] = max(transmitted.get(pid, 0), min(held, len(data)))
                if report.cut_short or not report.completed or sender.dropped:
                    unsent = True
                    break
        downlink.end_pass(los_utc, transmitted)
        completed = not unsent and (truth is not None or not (work.first or work.then))
        if feeds is not None:
            los = scheduled.los if truth is None else truth.los
            gondola, ground = feeds
            gondola.publish(
                pass_ended(
                    reports, pass_key=key, orbiter=scheduled.orbiter, aos_utc=scheduled.aos,
                    los_utc=los, cut_short=link_cut, completed=completed,
                    store_bytes_after=downlink.store.usage(), t_s=self._t_s(los),
                    seq=gondola.seq,
                )
            )  # fmt: skip
            on_ground = self.receiver.products()
            for pid in sorted(transmitted):
                if pid in on_ground:
                    ground.publish(on_ground[pid].message(t_s=self._t_s(los), seq=ground.seq))
        rejected: dict[str, int] = {}
        for r in reports:
            for k, v in r.rejected.items():
                rejected[k] = rejected.get(k, 0) + v
        record = PassRecord(
            key=key,
            orbiter=scheduled.orbiter,
            aos=aos_utc,
            los=los_utc,
            max_elevation_deg=None if truth is None else truth.max_elevation_deg,
            predicted_bytes=budget,
            true_bytes=0 if truth is None else truth.bytes,
            planned_bytes=work.plan.planned_bytes,
            planned_products=len({pid for pid, _ in (*work.first, *work.then)}),
            waiting_bases=work.plan.waiting_bases,
            goodput_bytes=sum(r.goodput_bytes for r in reports),
            confirmed=confirmed,
            cut_short=link_cut,
            completed=completed,
            efficiency=(
                sum(r.goodput_bytes for r in reports)
                / max(sum(r.air_bytes_to_receiver + r.air_bytes_to_sender for r in reports), 1)
            ),
            retransmitted_bytes=sum(r.retransmitted_bytes for r in reports),
            rejected=rejected,
            frames_corrupt=sum(sum(r.frames_corrupt.values()) for r in reports),
            frames_lost=sum(sum(r.frames_lost.values()) for r in reports),
            store_bytes_after=downlink.store.usage(),
        )
        self._append(record)
        if status is not None:
            status(
                f"pass {record.key}: {record.goodput_bytes / 1e6:.1f} MB delivered, "
                f"{record.confirmed} confirmations"
            )
        return record

    def _t_s(self, t: datetime) -> float:
        """Flight time of ``t``, seconds from the epoch."""
        return (t - self.epoch).total_seconds()

    def _append(self, record: PassRecord) -> None:
        with self.log_path.open("a") as f:
            f.write(json.dumps(record.as_dict(), sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.records.append(record)


#: Coarse ground cells for the planner's coverage term, metres.
COVERAGE_CELL_M = 250.0
#: Richness classes of the summary: upper bounds of "low" and "medium".
RICHNESS_CLASSES = (("low", 1.0 / 3.0), ("medium", 2.0 / 3.0), ("high", 1.0))


def footprint_cells(
    x_m: float, y_m: float, half_m: float, cell_m: float = COVERAGE_CELL_M
) -> list[int]:
    """Ids of the coarse ground cells a square footprint covers (a 2-D index in one int)."""
    c0, c1 = math.floor((x_m - half_m) / cell_m), math.floor((x_m + half_m) / cell_m)
    r0, r1 = math.floor((y_m - half_m) / cell_m), math.floor((y_m + half_m) / cell_m)
    return [(r + 2**20) * 2**21 + (c + 2**20) for r in range(r0, r1 + 1) for c in range(c0, c1 + 1)]


class FlightDownlink:
    """The downlink through a simulated flight: store, on-board planning, relay passes.

    The flight calls :meth:`passes_until` before each frame (the passes whose AOS has come),
    :meth:`add_frame` after it, :meth:`set_richness` when the on-board science has assessed a
    frame (a few frames later), and :meth:`finish` after the last one (the DEM tiles, then the
    passes of the tail until everything is on the ground or ``tail_s`` has gone). A frame is
    stored with the richness of the last frame assessed (the ground it sees is next to that
    frame's) until its own assessment replaces it.

    Parameters
    ----------
    scenario : Scenario
    run_dir : Path
    epoch : datetime
        The flight's t = 0.
    start_site : (lat_deg, lon_deg, alt_m)
        The release point (the start of the predicted track).
    speed_mps : float
        The nominal drift speed (toward the wind's direction) for the predicted track.
    true_site : callable (t_s) -> (lat_deg, lon_deg, alt_m)
        Where the balloon really is at flight time ``t_s`` (the simulator's truth; it may
        be asked for times after the last frame, when the balloon drifts on).
    status : callable, optional
        Receives one line per pass.
    model : RichnessModel, optional
        The on-board richness rule bases (the DEM tiles are rated with them); the shipped ones
        by default.
    feeds : tuple of Feed, optional
        The gondola's and the ground's telemetry feeds, for each pass's messages
        (:meth:`Relay.fly_pass`).
    """

    def __init__(
        self,
        scenario: Scenario,
        run_dir: Path,
        epoch: datetime,
        start_site: tuple[float, float, float],
        speed_mps: float,
        true_site: Callable[[float], tuple[float, float, float]],
        status: Callable[[str], None] | None = None,
        model: RichnessModel | None = None,
        feeds: tuple[Feed, Feed] | None = None,
    ) -> None:
        from ilp.onboard.downlink.manager import DownlinkConfig
        from ilp.onboard.store import ProductStore

        spec = scenario.downlink
        self.scenario, self.run_dir, self.epoch, self.status = scenario, run_dir, epoch, status
        #: The gondola's and the ground's telemetry feeds (None: no telemetry).
        self.feeds = feeds
        _claim(run_dir, scenario)
        self.store = ProductStore.open(run_dir / "store.sqlite", int(spec.store.capacity_mb * 1e6))
        self.downlink = Downlink(
            self.store,
            DownlinkConfig(
                layers_bpp=spec.layers_bpp,
                levels=3,
                high_water=spec.store.high_water,
                margin=spec.margin,
                dem_error_bound_m=spec.dem_error_bound_m,
            ),
        )
        # Stamped when the crash left the store (its last event): the log does not step back.
        last = max((_parse(e.t_utc) for e in self.store.events()), default=epoch)
        self.recovered = self.downlink.recover(_iso(max(last, epoch)))
        self.relay = Relay(scenario, run_dir, scenario.seed, epoch)
        self.speed_mps, self.toward_deg = speed_mps, scenario.wind.toward_deg
        self.track = drift_track(*start_site, epoch, speed_mps, self.toward_deg)
        self.schedule: list[orbit.Pass] = []
        self._horizon = epoch
        self.true_site = true_site
        #: The latest on-board position estimate: (lat, lon, alt, when).
        self.estimate = (*start_site, epoch)
        self.occupancy: list[dict[str, Any]] = []
        self._now_s = 0.0
        self.model = model or RichnessModel.shipped()
        #: The richness a frame is stored with until its own assessment (the last one made).
        self.provisional_richness = 0.5

    def _extend(self, until: datetime) -> None:
        """Predict passes (over the forecast track) at least to ``until``, a day at a time.

        Each day is predicted with an hour past its end, and a pass belongs to the day its AOS
        falls in, so a pass across midnight is neither cut in two nor counted twice; a pass
        already in progress at a day's start (clipped there) belongs to the day before, except
        at the flight's start.
        """
        while self._horizon < until:
            start, end = self._horizon, self._horizon + timedelta(days=1)
            found = self.relay.predict(self.track, start, end + timedelta(hours=1))
            self.schedule += [
                p for p in found if (start < p.aos or start == self.epoch) and p.aos < end
            ]
            self._horizon = end

    def replan(
        self,
        now: datetime,
        comms: orbit.CommsConfig | None = None,
        speed_mps: float | None = None,
        toward_deg: float | None = None,
    ) -> None:
        """An uplink from the ground: a new comms window function, or a new drift forecast.

        The passes not yet begun at ``now`` are dropped and predicted again from ``now``
        (the passes that are over or under way stay); a new forecast starts its track at the
        latest on-board position estimate.
        """
        if comms is not None:
            self.relay.comms = comms
        if speed_mps is not None:
            self.speed_mps = speed_mps
        if toward_deg is not None:
            self.toward_deg = toward_deg
        lat, lon, alt, when = self.estimate
        self.track = drift_track(lat, lon, alt, when, self.speed_mps, self.toward_deg)
        self.schedule = [p for p in self.schedule if p.aos <= now]
        self._horizon = max(now, self.epoch)

    def passes_until(self, t: datetime) -> list[PassRecord]:
        """Fly every pass whose AOS is at or before ``t`` and that no run has flown yet."""
        self._extend(t + timedelta(hours=1))
        out = []
        done = self.relay.done
        for p in self.schedule:
            if p.aos > t:
                break
            if _pass_key(p) in done or p.bytes <= 0:
                continue
            lat, lon, alt, when = self.estimate
            forecast = drift_track(lat, lon, alt, when, self.speed_mps, self.toward_deg)
            predicted = self.relay.same_pass(p, forecast)
            # The truth: where the balloon is now (at the frame that follows the AOS, or at
            # the AOS itself once the frames are over).
            lat, lon, alt = self.true_site(max((p.aos - self.epoch).total_seconds(), self._now_s))
            site = (lat, lon, ellipsoid_height_m(lat, alt))
            out.append(
                self.relay.fly_pass(self.downlink, p, predicted, site, self.status, self.feeds)
            )
            self._log(p.los)
        return out

    def _log(self, t: datetime) -> None:
        """The store's occupancy at ``t`` (a frame stored, a pass's LOS): a row of
        ``downlink/occupancy.csv``, and the gondola's ``store_occupancy`` telemetry."""
        gondola = None if self.feeds is None else self.feeds[0]
        t_s = (t - self.epoch).total_seconds()
        occupancy = store_occupancy(self.store, t_s=t_s, seq=0 if gondola is None else gondola.seq)
        self.occupancy.append(
            {
                "utc": _iso(t),
                "t_s": t_s,
                "stored_bytes": occupancy.stored_bytes,
                "capacity_bytes": occupancy.capacity_bytes,
                "raw_products": occupancy.raw_products,
                "pending_products": occupancy.pending_products,
            }
        )
        if gondola is not None:
            gondola.publish(occupancy)

    def add_frame(
        self,
        row: dict[str, Any],
        image: Any,
        bits: int,
        footprint_half_m: float,
    ) -> None:
        """Store a frame's products (what the on-board knows: estimate, not truth)."""
        when = _parse(row["utc"])
        utc = _iso(when)  # one format in the store, so its times compare as strings too
        self._now_s = float(row["t_s"])
        if row.get("est_lat_deg") is not None:
            self.estimate = (row["est_lat_deg"], row["est_lon_deg"], row["est_alt_m"], when)
        est = {k: row.get(k) for k in ("est_x_m", "est_y_m", "est_alt_m", "est_lat_deg",
                                        "est_lon_deg", "est_qw", "est_qx", "est_qy", "est_qz",
                                        "fused_x_m", "fused_y_m", "fused_alt_m")}  # fmt: skip
        meta = {
            "t_s": row["t_s"],
            "altimeter_range_m": row["altimeter_range_m"],
            "exposure": row["exposure"],
            "nav_method": row["nav_method"],
        }
        fused = row.get("fused_x_m") is not None
        x = row.get("fused_x_m") if fused else row.get("est_x_m")
        y = row.get("fused_y_m") if fused else row.get("est_y_m")
        cells = [] if x is None or y is None else footprint_cells(x, y, footprint_half_m)
        self.downlink.add_frame(
            row["frame"], utc, image, bits=bits, richness=self.provisional_richness, pose=est,
            meta=meta, cells=cells,
        )  # fmt: skip
        relief = self.downlink.reliefs[-1] if self.downlink.reliefs else None
        if relief is not None and relief.truncated and self.status is not None:
            self.status(
                f"memory pressure at frame {row['frame']}: {relief.layers_dropped} quality layers "
                f"dropped from {relief.truncated} products (no frame dropped)"
            )
        self._log(when)

    def set_richness(self, assessment: Assessment, t_s: float) -> None:
        """A frame's science assessment, made at flight time ``t_s``: its richness and ROI
        weights replace the provisional ones (an unassessed frame keeps them)."""
        if not math.isfinite(assessment.richness):
            return
        utc = _iso(self.epoch + timedelta(seconds=t_s))
        self.downlink.set_richness(assessment.frame, utc, assessment.richness, assessment.roi)
        self.provisional_richness = assessment.richness

    def finish(
        self,
        end: datetime,
        dem_path: Path | None,
        last_frame: int,
        progress: Callable[[int, int], None] | None = None,
    ) -> None:
        """Store the DEM tiles, then fly the tail's passes until nothing is left to send.

        ``progress`` is called with (passes of the tail flown or skipped, passes in the tail)
        before the first and after each; the tail ends early once everything is confirmed.
        """
        if dem_path is not None and dem_path.exists():
            self._add_dem(dem_path, _iso(end), last_frame)
        limit = end + timedelta(seconds=self.scenario.downlink.tail_s)
        self._extend(limit)
        tail = [p for p in self.schedule if end <= p.aos <= limit]
        for done, p in enumerate(tail):
            if progress is not None:
                progress(done, len(tail))
            if not self.downlink.pending():
                break
            self.passes_until(p.aos)
        if progress is not None:
            progress(len(tail), len(tail))

    def _add_dem(self, path: Path, utc: str, frame: int) -> None:
        import rasterio
        from rasterio.windows import Window

        size = self.scenario.downlink.dem_tile_cells
        # Tile by tile: the mosaic's bounding box of a diagonal 100 km track is ~10⁸ cells,
        # which read whole (and copied) took over a gigabyte.
        with rasterio.open(path) as src:
            nodata = src.nodata
            cell = abs(src.transform.a)
            transform, crs = src.transform, src.crs
            for r in range(0, src.height, size):
                for c in range(0, src.width, size):
                    window = Window(c, r, min(size, src.width - c), min(size, src.height - r))
                    tile = src.read(1, window=window).astype(np.float32)
                    if nodata is not None:
                        tile[tile == nodata] = np.nan
                    if not np.isfinite(tile).any():
                        continue
                    # Rated at every science level: the flight is over, there is time.
                    dem = Dem(tile, transform @ Affine.translation(c, r), crs, float("nan"))
                    rated = assess(-1, dem, None, self.scenario.camera.bits, self.model)
                    richness = rated.richness if math.isfinite(rated.richness) else 0.0
                    self.downlink.add_dem_tile(
                        f"r{r // size:03d}c{c // size:03d}", utc, tile, frame=frame,
                        richness=richness, meta={"row0": r, "col0": c, "cell_m": cell},
                    )  # fmt: skip

    def summary(self) -> dict[str, Any]:
        """The ``downlink`` section of summary.json (docs/run-folder.md)."""
        rows = self.store.summaries()
        records = self.relay.records
        images = [r for r in rows if r.kind == "image"]
        returned = [r for r in images if r.layer_ends and r.confirmed_bytes >= r.layer_ends[0]]
        by_class: dict[str, dict[str, int]] = {}
        lo = 0.0
        for name, hi in RICHNESS_CLASSES:
            members = [
                r for r in images if lo <= r.priority < hi or (hi == 1.0 and r.priority >= lo)
            ]
            got = [r for r in members if r in returned]
            by_class[name] = {
                "frames": len(members),
                "returned": len(got),
                "refined": sum(
                    r.confirmed_bytes >= r.layer_ends[min(1, len(r.layer_ends) - 1)]
                    and len(r.layer_ends) > 1
                    for r in got
                ),
                "complete": sum(r.confirmed_bytes >= r.size for r in got),
            }
            lo = hi
        latency = self._latencies()
        problems = self.store.check()
        return {
            "store": "store.sqlite",
            "ground": "ground/",
            "passes": len(records),
            "passes_cut_short": sum(r.cut_short for r in records),
            "passes_incomplete": sum(not r.completed for r in records),
            "predicted_bytes": sum(r.predicted_bytes for r in records),
            "pass_bytes": sum(r.true_bytes for r in records),
            "goodput_bytes": sum(r.goodput_bytes for r in records),
            "bytes_returned": int(sum(r.confirmed_bytes for r in rows)),
            "products": len(rows),
            "products_returned": sum(r.confirmed_bytes > 0 for r in rows),
            "products_complete": sum(r.confirmed_bytes >= r.size for r in rows),
            "frames": len(images),
            "frames_returned": len(returned),
            "returned_by_richness": by_class,
            "latency_s": latency,
            "storage_peak_bytes": max(
                [self.downlink.peak_usage_bytes] + [o["stored_bytes"] for o in self.occupancy]
            ),
            "capacity_bytes": self.store.capacity_bytes,
            "quality_reductions": sum(r.layers_dropped > 0 for r in rows),
            "layers_dropped": sum(r.layers_dropped for r in rows),
            "bytes_dropped": sum(r.bytes_dropped for r in rows),
            "retransmitted_bytes": sum(r.retransmitted_bytes for r in records),
            "frames_rejected": {
                k: sum(r.rejected.get(k, 0) for r in records)
                for k in sorted({k for r in records for k in r.rejected})
            },
            "recovered_after_restart": self.recovered,
            "store_problems": [str(p) for p in problems],
        }

    def _latencies(self) -> dict[str, float | None]:
        """Acquisition to the ground's first confirmation of each image's base layer."""
        first: dict[str, str] = {}
        for e in self.store.events():
            if e.action == "confirm" and e.product_id not in first:
                first[e.product_id] = e.t_utc
        delays = []
        for r in self.store.summaries():
            if r.kind == "image" and r.product_id in first:
                a, b = _parse(r.created_utc), _parse(first[r.product_id])
                delays.append((b - a).total_seconds())
        if not delays:
            return {"median": None, "p90": None, "max": None}
        d = np.asarray(delays)
        return {
            "median": float(np.median(d)),
            "p90": float(np.percentile(d, 90)),
            "max": float(d.max()),
        }

    def close(self) -> None:
        """Write the occupancy log and close the store."""
        path = self.run_dir / "downlink" / "occupancy.csv"
        cols = ["utc", "t_s", "stored_bytes", "capacity_bytes", "raw_products", "pending_products"]
        lines = [",".join(cols)] + [",".join(str(o[c]) for c in cols) for o in self.occupancy]
        path.write_text("\n".join(lines) + "\n")
        self.store.close()


def _claim(run_dir: Path, scenario: Scenario) -> None:
    """Tie the run folder's store to this flight: a rerun resumes only the same scenario."""
    import hashlib

    digest = hashlib.sha256(scenario.model_dump_json().encode()).hexdigest()
    path = run_dir / "downlink" / "flight.json"
    if path.exists():
        try:
            held = json.loads(path.read_text()).get("scenario_sha256")
        except (json.JSONDecodeError, AttributeError):
            held = None
        if held is not None and held != digest:
            raise InputError(
                f"{run_dir}: its store and ground folder belong to another flight (scenario "
                f"digest {held[:12]}…, this one {digest[:12]}…); fly into a new --out folder or "
                "remove store.sqlite, ground/ and downlink/ to start over"
            )
        if held == digest:
            return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"scenario_sha256": digest, "scenario": scenario.name}))
    os.replace(tmp, path)


def audit_run(run_dir: Path) -> list[str]:
    """Check a run folder's store against its ground: the downlink's safety invariants.

    The store is opened read-only; the ground folder is opened as the receiver opens it
    (which cuts back an index torn by a crash). The problems, each naming the product:
    anything the store's own :meth:`~ilp.onboard.store.ProductStore.check` finds (digests,
    sizes, states, the events log replayed against the life cycle), a product confirmed or
    deleted on board that the ground does not hold byte for byte up to what was confirmed,
    and a ground copy whose digest differs from the store's confirmed prefix.
    """
    import hashlib

    from ilp.onboard.store import ProductStore

    problems: list[str] = []
    store = ProductStore.open_readonly(run_dir / "store.sqlite")
    try:
        problems += [str(p) for p in store.check()]
        ground = Receiver(run_dir / "ground", ReceiverConfig(durable=False))
        held = ground.products()
        for s in store.summaries():
            if s.confirmed_bytes == 0:
                continue
            rec = store.get(s.product_id)
            g = held.get(s.product_id)
            if g is None or g.verified_bytes < s.confirmed_bytes:
                got = 0 if g is None else g.verified_bytes
                problems.append(
                    f"{s.product_id}: {s.confirmed_bytes} bytes confirmed ({s.state}) but the "
                    f"ground holds {got} verified"
                )
                continue
            prefix = ground.read(s.product_id)[: s.confirmed_bytes]
            if hashlib.sha256(prefix).hexdigest() != rec.confirmed_sha256:
                problems.append(f"{s.product_id}: the ground's copy is not the confirmed bytes")
    finally:
        store.close()
    return problems
