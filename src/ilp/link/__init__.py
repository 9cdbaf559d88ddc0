"""The downlink link protocol: hail, commands, selective-repeat transfer, confirmation.

Modelled on CCSDS Proximity-1 (CCSDS 211.0-B): a pass starts with a hail that opens a
session, the responder can send directives, and the data move as framed, sequence-numbered,
CRC-protected transfers. The reliable part is selective repeat with range acknowledgements
(the receiver reports which byte ranges of each product it holds, the sender resends only the
gaps) and an end-to-end receipt confirmation by SHA-256, after which the flight store may
delete its copy.

This package is the wire protocol both ends share, with no I/O: the frames and their payloads
(:mod:`ilp.link.frames`), their authentication (:mod:`ilp.link.auth`: HMAC-SHA256 tags under a
pre-shared :class:`LinkKey`, session nonces, the anti-replay window), the byte-range sets the
acknowledgements carry (:mod:`ilp.link.ranges`), the key, session and sequence numbers of an
endpoint (:mod:`ilp.link.endpoint`) and the bytes a pass's planner may share
(:mod:`ilp.link.budget`).
The two endpoints, driven by simulated time (no sockets, threads or sleeping), live where
they run:

* ``ilp.onboard.downlink.sender.Sender``, on the gondola: given the planner's ordered work list
  for a pass, it hails, offers products, sends ``DATA`` frames and answers commands.
* ``ilp.ground.receiver.Receiver``, on the ground or relay side: persists what it holds in a
  directory so a transfer resumes across passes and across a crash; it reports held ranges,
  confirms complete prefixes and sends commands.

The link is half-duplex: the sender transmits a burst (offers, data, acknowledgements) closed
by a ``POLL``; after a turnaround the receiver answers (commands, ``CONFIRM`` and ``STATUS``
frames). ``ilp.sim.link_pass.run_pass`` plays a pass between the two over a simulated channel.
Every frame that fails a check is dropped and counted by its :class:`Rejection` in the
endpoint's ``rejected`` counter; the receive path never raises. ``docs/link.md`` gives the
frame types, the rules of each step and the measured goodput.
"""

from ilp.link.auth import KEY_MIN_BYTES, NONCE_BYTES, TAG_BYTES, LinkKey, ReplayWindow
from ilp.link.budget import plannable_bytes
from ilp.link.frames import (
    HEADER_BYTES,
    PROTOCOL_VERSION,
    TRAILER_BYTES,
    CommandCode,
    CommandStatus,
    ContextFor,
    Direction,
    FrameType,
    LinkFrame,
    Rejection,
    decode_frame,
    encode_frame,
    frame_context,
    parse_listing,
)
from ilp.link.ranges import RangeSet

__all__ = [
    "HEADER_BYTES",
    "KEY_MIN_BYTES",
    "NONCE_BYTES",
    "PROTOCOL_VERSION",
    "TAG_BYTES",
    "TRAILER_BYTES",
    "CommandCode",
    "CommandStatus",
    "ContextFor",
    "Direction",
    "FrameType",
    "LinkFrame",
    "LinkKey",
    "RangeSet",
    "Rejection",
    "ReplayWindow",
    "decode_frame",
    "encode_frame",
    "frame_context",
    "parse_listing",
    "plannable_bytes",
]
