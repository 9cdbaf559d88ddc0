"""On-board downlink: the planner that shares each relay pass among the stored products, the
manager that keeps the store and the passes in step, and the link protocol that delivers the
bytes (its receiving end, :class:`~ilp.onboard.downlink.sender.Receiver`, is the ground's)."""

__all__: list[str] = []
