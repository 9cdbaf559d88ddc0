"""The on-board downlink manager over a real store, codec and link (ideal channel)."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from ilp import codec
from ilp.errors import InputError
from ilp.ground.receiver import Receiver
from ilp.link import FrameType, LinkKey, decode_frame, encode_frame
from ilp.onboard.downlink.manager import Downlink, DownlinkConfig, PassWork, image_id
from ilp.onboard.downlink.sender import Sender, WorkItem
from ilp.onboard.store import DigestMismatch, ProductState, ProductStore
from ilp.scenario import SIMULATOR_TEST_KEY_HEX
from ilp.sim.link_pass import IdealChannel, PassWindow, run_pass

KEY = LinkKey.from_hex(SIMULATOR_TEST_KEY_HEX)

SIDE = 256


def _image(k: int) -> np.ndarray:
    rng = np.random.default_rng(k)
    relief = gaussian_filter(rng.normal(size=(SIDE, SIDE)), 2.0)
    return np.clip(1500 + 4000 * relief, 0, 4095).astype(np.uint16)


def _utc(t_s: float) -> str:
    minutes, seconds = divmod(t_s, 60)
    return f"2027-03-01T16:{int(minutes):02d}:{seconds:06.3f}Z"


def _fill(dl: Downlink, n: int, t0: float = 0.0) -> None:
    for k in range(n):
        dl.add_frame(
            k,
            _utc(t0 + 10 * k),
            _image(k),
            bits=12,
            richness=0.2 + 0.6 * (k % 2),
            pose={"x_m": 100.0 * k},
            meta={"t_s": 10.0 * k},
            cells=[k, k + 1],
        )


def _fly(dl: Downlink, work: PassWork, receiver: Receiver, t_s: float, utc: str) -> int:
    """Run both phases of a pass over an ideal channel; return the goodput bytes."""
    sender = Sender(key=KEY, on_confirmed=lambda p, n, sha: dl.on_confirmed(p, n, sha, utc))
    goodput, sent = 0, {}
    for phase in (work.first, work.then):
        if not phase:
            continue
        sender.set_work([WorkItem.of(p, d, dl.offered_size(p)) for p, d in phase])
        rep = run_pass(sender, receiver, IdealChannel(), PassWindow.constant(t_s, t_s + 600, 2e6))
        goodput += rep.goodput_bytes
        sent |= {p: min(sender.held_bytes(p) or 0, len(d)) for p, d in phase}
    dl.end_pass(utc, sent)
    return goodput


@pytest.fixture
def store(tmp_path: Path) -> ProductStore:
    return ProductStore.open(tmp_path / "store.sqlite", 200_000_000)


def test_everything_delivered_byte_for_byte_then_deleted(
    store: ProductStore, tmp_path: Path
) -> None:
    dl = Downlink(store, DownlinkConfig(margin=0.0))
    _fill(dl, 4)
    work = dl.plan(_utc(100), 10_000_000)
    planned = {p: d for p, d in (*work.first, *work.then)}
    receiver = Receiver(tmp_path / "ground", key=KEY)
    _fly(dl, work, receiver, 0.0, _utc(160))
    for s in store.summaries():
        assert s.state is ProductState.DELETED, s
        assert s.confirmed_bytes == s.size
    for pid, data in planned.items():
        assert receiver.read(pid)[: len(data)] == data
    # The ground decodes each frame at the quality of the top layer: near the original.
    for k in range(4):
        got = codec.decode_frame(receiver.read(image_id(k))).astype(float)
        err = got - _image(k)
        assert 20 * np.log10(4095 / np.sqrt(np.mean(err**2))) > 45.0
    assert store.check() == []


def test_a_pass_gives_the_freed_pages_back_to_the_file_system(
    store: ProductStore, tmp_path: Path
) -> None:
    dl = Downlink(store, DownlinkConfig(margin=0.0))
    _fill(dl, 12)  # twelve raw frames: the file's high-water mark

    def on_disk() -> int:  # the file and its write-ahead log
        return sum(p.stat().st_size for p in tmp_path.glob("store.sqlite*"))

    high = on_disk()
    assert high > 12 * SIDE * SIDE * 2
    work = dl.plan(_utc(200), 50_000_000)
    _fly(dl, work, Receiver(tmp_path / "ground", key=KEY), 0.0, _utc(260))
    assert all(s.state is ProductState.DELETED for s in store.summaries())
    assert on_disk() < 0.25 * high
    assert store.check() == []


def test_a_short_pass_sends_every_base_then_the_next_refines(
    store: ProductStore, tmp_path: Path
) -> None:
    dl = Downlink(store, DownlinkConfig(margin=0.0))
    _fill(dl, 6)
    dl.plan(_utc(90), 0)  # encodes the frames; plans nothing
    rows = store.summaries()
    budget = sum(s.layer_ends[0] if s.kind == "image" else s.size for s in rows)
    work = dl.plan(_utc(100), budget)
    assert work.then == []
    receiver = Receiver(tmp_path / "ground", key=KEY)
    first = _fly(dl, work, receiver, 0.0, _utc(150))
    images = [s for s in store.summaries() if s.kind == "image"]
    assert all(s.confirmed_bytes == s.layer_ends[0] for s in images)
    assert all(s.state is ProductState.CONFIRMED for s in images)
    assert first <= budget
    # The next pass sends only bytes past the base layers.
    work = dl.plan(_utc(300), 10_000_000)
    second = _fly(dl, work, receiver, 1000.0, _utc(350))
    total = sum(s.size for s in store.summaries())
    assert first + second == total
    assert all(s.state is ProductState.DELETED for s in store.summaries())


def test_memory_pressure_lowers_quality_and_keeps_every_frame(tmp_path: Path) -> None:
    raw = SIDE * SIDE * 2
    store = ProductStore.open(tmp_path / "store.sqlite", int(2.5 * raw))
    dl = Downlink(store, DownlinkConfig(high_water=0.8))
    for k in range(12):
        dl.add_frame(k, _utc(10 * k), _image(k), bits=12, richness=0.5, pose={}, meta={}, cells=[k])
        assert store.usage() <= store.capacity_bytes
    images = [s for s in store.summaries() if s.kind == "image"]
    assert len(images) == 12
    assert all(s.state is not ProductState.DELETED for s in images)
    assert store.usage() <= 0.8 * store.capacity_bytes
    assert any(r.encoded for r in dl.reliefs)
    dropped = sum(s.layers_dropped for s in images)
    assert dropped > 0
    assert all(s.n_layers >= 1 for s in images if s.state is not ProductState.ACQUIRED)
    assert store.check() == []


def test_recover_puts_back_what_a_crash_left_queued(tmp_path: Path) -> None:
    path = tmp_path / "store.sqlite"
    store = ProductStore.open(path, 100_000_000)
    dl = Downlink(store)
    _fill(dl, 3)
    dl.plan(_utc(60), 10_000_000)
    assert store.summaries([ProductState.QUEUED])
    store.close()
    again = Downlink(ProductStore.open(path))
    assert again.recover(_utc(61)) > 0
    assert again.store.summaries([ProductState.QUEUED]) == []
    assert again.store.check() == []


def test_replayed_frames_change_nothing(store: ProductStore) -> None:
    dl = Downlink(store)
    _fill(dl, 3)
    before = store.summaries()
    _fill(Downlink(store), 3)
    assert store.summaries() == before


def test_a_wrong_digest_is_refused_and_nothing_is_deleted(store: ProductStore) -> None:
    dl = Downlink(store)
    _fill(dl, 1)
    dl.plan(_utc(60), 10_000_000)
    pid = image_id(0)
    with pytest.raises(DigestMismatch, match="not confirmed"):
        dl.on_confirmed(pid, store.get(pid).size, "0" * 64, _utc(61))
    assert store.get(pid).state is not ProductState.DELETED


def test_bad_frames_are_named(store: ProductStore) -> None:
    dl = Downlink(store)
    with pytest.raises(InputError, match="uint16"):
        dl.add_frame(0, _utc(0), np.zeros((8, 8), np.float32), bits=12, richness=0.5, pose={},
                     meta={})  # fmt: skip
    with pytest.raises(InputError, match="richness"):
        dl.add_frame(0, _utc(0), _image(0), bits=12, richness=1.5, pose={}, meta={})


def test_the_science_assessment_sets_priority_and_roi(
    store: ProductStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    import ilp.onboard.downlink.manager as manager

    dl = Downlink(store)
    _fill(dl, 2)
    roi = np.array([[1.0, 0.2], [0.2, 0.2]])
    dl.set_richness(0, _utc(30), 0.93, roi)
    assert store.get(image_id(0)).priority == 0.93
    ev = store.events(image_id(0))[-1]
    assert ev.action == "prioritise" and ev.detail == {"from": 0.2, "to": 0.93}
    n = len(store.events())
    dl.set_richness(0, _utc(31), 0.93, roi)  # the same again: nothing to log
    assert len(store.events()) == n
    seen: dict[str, object] = {}
    real = manager.codec.encode

    def spy(samples: np.ndarray, **kw: Any) -> Any:
        seen[str(kw["metadata"]["product"])] = kw["roi"]
        return real(samples, **kw)

    monkeypatch.setattr(manager.codec, "encode", spy)
    dl.plan(_utc(60), 10_000_000)  # encodes the raw frames with their ROI weights
    assert seen[image_id(1)] is None
    weights = seen[image_id(0)]
    assert isinstance(weights, np.ndarray) and weights.shape == (1, 1)  # one 256-px tile
    with pytest.raises(InputError, match="richness must be in"):
        dl.set_richness(1, _utc(70), 1.2)
    assert store.check() == []


def test_a_forged_confirm_deletes_nothing_from_the_store(
    store: ProductStore, tmp_path: Path
) -> None:
    """A CONFIRM right in every field the air shows (session, sequence, product key, prefix
    length and digest from the offer, the nonces) but tagged without the link key is rejected:
    the product stays in the store until the real ground confirms it."""
    dl = Downlink(store, DownlinkConfig(margin=0.0))
    _fill(dl, 1)
    work = dl.plan(_utc(100), 10_000_000)
    first = [WorkItem.of(p, d, dl.offered_size(p)) for p, d in work.first]
    receiver = Receiver(tmp_path / "ground", key=KEY)
    sender = Sender(key=KEY, on_confirmed=lambda p, n, sha: dl.on_confirmed(p, n, sha, _utc(150)))
    sender.set_work(first)
    sender.begin_pass()
    receiver.begin_pass()
    offers: dict[int, tuple[int, bytes]] = {}
    for f in sender.burst(100_000):  # the hail
        receiver.receive(f)
    for f in receiver.reply():
        sender.receive(f)
    for f in sender.burst(100):  # the offers, which an eavesdropper reads
        frame = decode_frame(f, 65535, key=KEY, context=sender.auth_context)
        assert not isinstance(frame, str)
        if frame.type is FrameType.OFFER:
            n, _, sha, _ = struct.unpack_from(">QQ32sB", frame.payload)
            offers[frame.product] = (n, sha)
    attacker = LinkKey(b"the attacker's guess at the key!")
    for k, (product, (n, sha)) in enumerate(offers.items()):
        forged = encode_frame(
            FrameType.CONFIRM,
            sender.session,
            900 + k,
            key=attacker,
            context=sender.auth_context,
            product=product,
            payload=struct.pack(">Q32s", n, sha),
        )
        assert sender.receive(forged) == "bad_tag"
    assert len(offers) == len(first) and sender.rejected == {"bad_tag": len(offers)}
    assert all(s.confirmed_bytes == 0 for s in store.summaries())
    assert not any(s.state is ProductState.DELETED for s in store.summaries())
    # The real ground, holding the key, confirms them; then the store deletes them.
    run_pass(sender, receiver, IdealChannel(), PassWindow.constant(0.0, 600.0, 2e6))
    assert all(store.get(it.product_id).confirmed_bytes == len(it.data) for it in first)
