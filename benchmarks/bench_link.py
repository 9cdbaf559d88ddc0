"""Benchmark: the downlink link protocol over the simulated relay channel.

For each bit error rate and DATA payload size, a volume of products (random bytes in sizes of
JPEG 2000 tiles) is delivered over as many passes as it takes. Passes last ``--pass-s`` seconds
with an adaptive rate: a sine over the pass (low at the horizon, high overhead) between
``--rate-min-kbps`` and ``--rate-max-kbps``, set to the next lower power of two as Electra's
rate steps are; replies go back at a quarter of that rate (at least 8 kbit/s). The channel adds
drop-outs (Gilbert–Elliott, mean 60 s good, 2 s lost) and cuts a pass at a random time with
probability ``--cut``. A clean run (no errors, drop-outs or cuts) gives the protocol's own
overhead.

Figures per run: goodput fraction (new product bits over the link's capacity in the time the
passes were used: ∫ rate dt), air efficiency (product bytes over all bytes on the air, both
ways), passes needed, retransmitted bytes. Each payload size runs fixed, and the largest also
adaptive (the sender sizes frames to the loss it sees; the median size it chose is shown).

The peer is the analytic bound of an ideal selective-repeat ARQ with the same frames and no
turnarounds, replies or timeouts, ``P / (P + H) * (1 - BER) ** (8 * (P + H)) * (1 - d)`` with
``H`` the header, CRC and sync marker bytes and ``d`` the drop-out fraction of time (Bertsekas &
Gallager, Data Networks, §2.4); for the adaptive run, at the best payload for the true BER. The
ratio says how much of that bound the protocol reaches. The receiver syncs to disk every turn
(``durable``), so frames/s is bound by fsync, not by the protocol's code.

Run::

    .venv/bin/python benchmarks/bench_link.py [--volume-mb 40] [--seed 0] [--ber 0 1e-5 1e-4]
        [--payload 256 1024] [--only-adaptive]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ilp.ground.receiver import Receiver
from ilp.link import HEADER_BYTES, TRAILER_BYTES, LinkKey
from ilp.onboard.downlink.sender import Sender, SenderConfig, WorkItem
from ilp.scenario import SIMULATOR_TEST_KEY_HEX
from ilp.sim.channel import Channel, ChannelConfig
from ilp.sim.link_pass import LinkTiming, PassWindow, run_pass
from ilp.streams import stream

__all__ = ["main"]

SYNC_BYTES = 4


def _rate_profile(pass_s: float, lo_kbps: float, hi_kbps: float):
    levels = 2.0 ** np.arange(np.floor(np.log2(lo_kbps)), np.ceil(np.log2(hi_kbps)) + 1)

    def rate(t_rel: float) -> float:
        x = lo_kbps + (hi_kbps - lo_kbps) * math.sin(
            math.pi * min(max(t_rel, 0.0), pass_s) / pass_s
        )
        return 1000.0 * float(levels[levels <= max(x, levels[0])].max())

    return rate


def _capacity_bits(rate, t0: float, t1: float, step: float = 0.05) -> float:
    ts = np.arange(t0, t1, step)
    return float(sum(rate(t) for t in ts) * step)


def _campaign(
    products: dict[str, bytes],
    cfg: ChannelConfig,
    payload: int,
    adaptive: bool,
    pass_s: float,
    lo: float,
    hi: float,
    seed: int,
    max_passes: int,
) -> dict[str, float]:
    rate_rel = _rate_profile(pass_s, lo, hi)
    confirmed: set[str] = set()
    with tempfile.TemporaryDirectory() as tmp:
        key = LinkKey.from_hex(SIMULATOR_TEST_KEY_HEX)  # both ends authenticate, as flown
        receiver = Receiver(Path(tmp) / "ground", key=key)
        sender = Sender(
            SenderConfig(payload_bytes=payload, adaptive_payload=adaptive),
            key=key,
            on_confirmed=lambda p, n, h: confirmed.add(p),
        )
        channel = Channel(cfg, stream(seed, "link-bench-channel"))
        passes = 0
        good = air = offered = retx = 0
        capacity = 0.0
        cut = 0
        wall = time.perf_counter()
        frames = 0
        payloads: list[int] = []
        while len(confirmed) < len(products) and passes < max_passes:
            t0 = 10_000.0 * passes
            sender.set_work([WorkItem.of(p, b) for p, b in products.items() if p not in confirmed])

            def rate(t: float, t0: float = t0) -> float:
                return rate_rel(t - t0)

            def reply(t: float, t0: float = t0) -> float:
                return max(8000.0, rate_rel(t - t0) / 4)

            rep = run_pass(
                sender,
                receiver,
                channel,
                PassWindow(t0, t0 + pass_s, rate, reply),
                LinkTiming(),
            )
            passes += 1
            cut += rep.cut_short
            good += rep.goodput_bytes
            air += rep.air_bytes_to_receiver + rep.air_bytes_to_sender
            offered += rep.bytes_offered
            retx += rep.retransmitted_bytes
            frames += sum(rep.frames_sent.values())
            payloads.append(sender.payload_bytes)
            capacity += _capacity_bits(rate, rep.start_s, rep.end_s)
        wall = time.perf_counter() - wall
        ok = all(receiver.read(p) == b for p, b in products.items() if p in confirmed)
    return {
        "passes": passes,
        "cut": cut,
        "delivered": len(confirmed) / len(products),
        "byte_exact": float(ok),
        "goodput_fraction": 8 * good / capacity if capacity else 0.0,
        "air_efficiency": good / air if air else 0.0,
        "retx_fraction": retx / offered if offered else 0.0,
        "frames_per_s": frames / wall,
        "last_payload": float(np.median(payloads)),
    }


def _ideal(payload: int, ber: float, lost_fraction: float) -> float:
    """Ideal selective repeat: every air bit carries payload or its frame's overhead."""
    h = HEADER_BYTES + TRAILER_BYTES + SYNC_BYTES
    return payload / (payload + h) * (1.0 - ber) ** (8 * (payload + h)) * (1.0 - lost_fraction)


def main() -> None:
    """Run the benchmark and print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume-mb", type=float, default=40.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ber", type=float, nargs="+", default=[0.0, 1e-5, 1e-4])
    ap.add_argument("--payload", type=int, nargs="+", default=[256, 1024])
    ap.add_argument("--pass-s", type=float, default=480.0)
    ap.add_argument("--rate-min-kbps", type=float, default=128.0)
    ap.add_argument("--rate-max-kbps", type=float, default=1024.0)
    ap.add_argument("--cut", type=float, default=0.3)
    ap.add_argument("--max-passes", type=int, default=200)
    ap.add_argument("--only-adaptive", action="store_true", help="skip the fixed payload sizes")
    args = ap.parse_args()

    rng = stream(args.seed, "link-bench-products")
    products: dict[str, bytes] = {}
    total = 0
    k = 0
    while total < args.volume_mb * 1e6:
        n = int(rng.integers(100_000, 2_000_000))
        products[f"tile-{k:05d}"] = rng.integers(0, 256, n, np.uint8).tobytes()
        total += n
        k += 1
    rate = _rate_profile(args.pass_s, args.rate_min_kbps, args.rate_max_kbps)
    per_pass = _capacity_bits(rate, 0.0, args.pass_s) / 8e6
    print(
        f"{len(products)} products, {total / 1e6:.1f} MB; passes of {args.pass_s:.0f} s at "
        f"{args.rate_min_kbps:.0f}-{args.rate_max_kbps:.0f} kbit/s ({per_pass:.1f} MB of "
        f"capacity each), seed {args.seed}"
    )
    print(
        "channel      payload      passes (cut)  delivered  goodput  air eff.  ideal SR  ratio"
        "  retx    frames/s"
    )
    runs = [("clean", ChannelConfig(), 0.0)]
    for ber in args.ber:
        cfg = ChannelConfig(ber=ber, mean_good_s=60.0, mean_dropout_s=2.0, cut_probability=args.cut)
        runs.append((f"BER {ber:.0e}", cfg, ber))
    variants = [] if args.only_adaptive else [(p, False) for p in args.payload]
    variants.append((max(args.payload), True))
    for name, cfg, ber in runs:
        for payload, adaptive in variants:
            r = _campaign(
                products,
                cfg,
                payload,
                adaptive,
                args.pass_s,
                args.rate_min_kbps,
                args.rate_max_kbps,
                args.seed,
                args.max_passes,
            )
            lost = cfg.dropout_fraction
            if adaptive:
                ideal = max(_ideal(p, ber, lost) for p in range(64, payload + 1, 64))
                label = f"<={payload} ({r['last_payload']:.0f})"
            else:
                ideal = _ideal(payload, ber, lost)
                label = f"{payload}"
            print(
                f"{name:12s} {label:>11s}  {r['passes']:4.0f} ({r['cut']:3.0f})   "
                f"{100 * r['delivered']:6.1f} %{'' if r['byte_exact'] else ' BAD'}  "
                f"{100 * r['goodput_fraction']:5.1f} %  {100 * r['air_efficiency']:5.1f} %  "
                f"{100 * ideal:6.1f} %  {r['goodput_fraction'] / ideal:5.3f}  "
                f"{100 * r['retx_fraction']:4.1f} %  {r['frames_per_s']:8.0f}"
            )
    print(f"(passes the volume needs at 100 % of the capacity: {total / 1e6 / per_pass:.2f})")


if __name__ == "__main__":
    main()
