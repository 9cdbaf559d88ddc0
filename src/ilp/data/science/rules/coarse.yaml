# The hand-written rule base over the coarse level (ilp.onboard.science.features): relief_log
# (log10(1 + relief in m)), slope_contrast (the slopes' 90th percentile over their median),
# slope_std_deg (the spread of the slopes) and slope_std_wide_deg (the same on a grid four
# times coarser); the starting point of `python -m ilp.sim.calibrate --extractor coarse`.
#
# Three kinds of ground, told apart by the frame itself, each with its own rule:
# - plains: under about 25 m of relief over a frame of a few km (relief_log below 1.4), where
#   the DEM's noise is of the size of the relief and only the coarser grid's slopes show the
#   ground's own swells;
# - cratered plains: relief, and steep walls on a gentle background (a high contrast);
# - rugged ground: relief, and steep slopes everywhere (a low contrast: uplands, valley sides).
# The contrast's boundary (2.4 to 3.2) lies between the two: a frame of either kind is ranked
# by one rule only. Within a kind, a wider spread of slopes is more of what a geologist looks
# for: walls next to flats, crater bowls, valley sides. The fitted consequents are affine in
# every input (first order); the constants here only order the kinds.
tnorm: min
default: 0.0
inputs:
  relief_log:
    low: [trapezoid, 0, 0, 1.4, 1.7]
    high: [trapezoid, 1.4, 1.7, 5, 5]
  slope_contrast:
    low: [trapezoid, 0, 0, 2.4, 3.2]
    high: [trapezoid, 2.4, 3.2, 100, 100]
  slope_std_deg:
    any: [trapezoid, 0, 0, 90, 90]
  slope_std_wide_deg:
    any: [trapezoid, 0, 0, 90, 90]
rules:
  - IF relief_log IS low THEN 0.15
  - IF relief_log IS high AND slope_contrast IS high THEN 0.85
  - IF relief_log IS high AND slope_contrast IS low THEN 0.75
