"""On-board downlink: the planner that shares each relay pass among the stored products, the
manager that keeps the store and the passes in step, and the sending end of the link protocol
that delivers the bytes (:mod:`ilp.onboard.downlink.sender`; the protocol is :mod:`ilp.link`'s,
its receiving end, :class:`~ilp.ground.receiver.Receiver`, the ground's)."""

__all__: list[str] = []
