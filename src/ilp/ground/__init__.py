"""Ground deployment: the link's receiving end, run evaluation and (later) the demonstrator shell.

Built so far: :class:`ilp.ground.receiver.Receiver`, the receiving end of the downlink link
that keeps what arrives on disk, :func:`ilp.ground.report.write_report`, the HTML report of a
run folder, and :func:`ilp.ground.terrain.write_feature_png`, a terrain feature map in the
paper's colours.
"""

__all__: list[str] = []
