"""Ground deployment: the link's receiving end, run evaluation and the demonstrator shell.

Built so far: :class:`ilp.ground.receiver.Receiver`, the receiving end of the downlink link
that keeps what arrives on disk, :func:`ilp.ground.report.write_report`, the HTML report of a
run folder, :func:`ilp.ground.terrain.write_feature_png`, a terrain feature map in the
paper's colours, and :mod:`ilp.ground.shell`, the shell's server (``ilp shell``), which
serves and replays run folders.
"""

__all__: list[str] = []
