"""Ground deployment: evaluation of run records and (later) the demonstrator shell.

Built so far: :func:`ilp.ground.report.write_report`, the HTML report of a run folder, and
:func:`ilp.ground.terrain.write_feature_png`, a terrain feature map in the paper's colours.
"""

__all__: list[str] = []
