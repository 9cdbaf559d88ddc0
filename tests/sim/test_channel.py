"""The simulated channel: its bit errors, drop-outs and cuts follow their stated statistics."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
from scipy import stats

from ilp.errors import InputError
from ilp.link import FrameType, LinkKey, decode_frame, encode_frame
from ilp.sim.channel import Channel, ChannelConfig

KEY = LinkKey(bytes(range(32)))


def _popcount_diff(a: bytes, b: bytes) -> int:
    x = np.bitwise_xor(np.frombuffer(a, np.uint8), np.frombuffer(b, np.uint8))
    return int(np.unpackbits(x).sum())


def test_bit_errors_follow_the_binomial_law_and_the_crc_sees_them() -> None:
    ber = 2e-4
    ch = Channel(ChannelConfig(ber=ber), np.random.default_rng(1))
    ch.begin_pass(0.0, 1e9)
    rng = np.random.default_rng(2)
    n_frames, size = 4000, 500
    flips = []
    corrupt = 0
    for k in range(n_frames):
        payload = rng.integers(0, 256, size - 36, np.uint8).tobytes()
        frame = encode_frame(FrameType.DATA, 1, k + 1, key=KEY, payload=payload)
        got = ch.transmit(frame, float(k), 0.01, "to_receiver")
        assert got is not None and len(got) == len(frame)
        d = _popcount_diff(frame, got)
        flips.append(d)
        if d:
            corrupt += 1
            # Every corrupted frame is caught by its CRC-32 (zlib's check, recomputed here).
            assert zlib.crc32(got[:-4]) != int.from_bytes(got[-4:], "big")
            assert decode_frame(got, 1000, key=KEY, context=b"") == "bad_crc"
    bits = n_frames * size * 8
    assert ch.stats.bits_flipped == sum(flips)
    assert ch.stats.corrupted == corrupt
    # Total flips ~ Binomial(bits, ber): a two-sided test at the 0.1 % level.
    assert stats.binomtest(sum(flips), bits, ber).pvalue > 1e-3
    # Frame error rate against 1 - (1 - ber)^L.
    fer = 1.0 - (1.0 - ber) ** (size * 8)
    assert stats.binomtest(corrupt, n_frames, fer).pvalue > 1e-3


def test_reply_direction_has_its_own_ber() -> None:
    ch = Channel(ChannelConfig(ber=0.0, reply_ber=0.01), np.random.default_rng(3))
    ch.begin_pass(0.0, 100.0)
    frame = bytes(200)
    assert all(ch.transmit(frame, 0.0, 0.0, "to_receiver") == frame for _ in range(50))
    flipped = sum(
        _popcount_diff(frame, ch.transmit(frame, 0.0, 0.0, "to_sender") or frame) for _ in range(50)
    )
    assert stats.binomtest(flipped, 50 * 1600, 0.01).pvalue > 1e-3


def test_dropouts_take_their_stationary_share_of_time() -> None:
    cfg = ChannelConfig(mean_good_s=3.0, mean_dropout_s=1.0)
    assert cfg.dropout_fraction == pytest.approx(0.25)
    ch = Channel(cfg, np.random.default_rng(4))
    ch.begin_pass(0.0, 20_000.0)
    # Probe instants: the fraction that falls in a drop-out.
    ts = np.linspace(0.0, 20_000.0, 40_001)
    bad = np.array([ch.in_dropout(t, t) for t in ts])
    assert abs(bad.mean() - 0.25) < 0.02
    spans = ch.dropouts
    lengths = spans[:, 1] - spans[:, 0]
    assert stats.kstest(lengths, "expon", args=(0, 1.0)).pvalue > 1e-3
    # A frame overlapping a drop-out is lost whole; one between drop-outs arrives.
    i = 10
    s, e = spans[i]
    assert ch.transmit(b"x" * 10, s - 0.001, 0.002, "to_receiver") is None
    gap_mid = 0.5 * (e + spans[i + 1, 0])
    assert ch.transmit(b"x" * 10, gap_mid, 1e-6, "to_receiver") == b"x" * 10


def test_cut_passes_end_at_a_uniform_time() -> None:
    ch = Channel(ChannelConfig(cut_probability=0.3), np.random.default_rng(5))
    ends = np.array([ch.begin_pass(100.0, 200.0) for _ in range(3000)])
    cut = ends < 200.0
    assert ch.stats.passes_cut == int(cut.sum())
    assert stats.binomtest(int(cut.sum()), 3000, 0.3).pvalue > 1e-3
    assert stats.kstest((ends[cut] - 100.0) / 100.0, "uniform").pvalue > 1e-3
    assert np.all(ends >= 100.0)


def test_same_seed_same_channel() -> None:
    cfg = ChannelConfig(ber=1e-3, mean_good_s=1.0, mean_dropout_s=0.2, cut_probability=0.5)
    out = []
    for _ in range(2):
        ch = Channel(cfg, np.random.default_rng(6))
        end = ch.begin_pass(0.0, 50.0)
        out.append(
            (end, [ch.transmit(bytes(300), 0.1 * k, 0.05, "to_receiver") for k in range(300)])
        )
    assert out[0] == out[1]


def test_no_impairment_is_the_identity() -> None:
    ch = Channel(ChannelConfig(), np.random.default_rng(7))
    assert ch.begin_pass(0.0, 10.0) == 10.0
    assert ch.transmit(b"abc", 1.0, 1.0, "to_sender") == b"abc"
    assert math.isinf(ch.config.mean_good_s) and ch.config.dropout_fraction == 0.0


@pytest.mark.parametrize(
    "kw",
    [
        {"ber": -0.1},
        {"ber": 0.7},
        {"reply_ber": 2.0},
        {"mean_good_s": 0.0},
        {"mean_dropout_s": -1.0},
        {"cut_probability": 1.5},
    ],
)
def test_bad_settings_raise_input_error(kw: dict[str, float]) -> None:
    with pytest.raises(InputError, match="ChannelConfig"):
        ChannelConfig(**kw)
