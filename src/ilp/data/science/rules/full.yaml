# The hand-written rule base over every level of the assessment (ilp.onboard.science.assess):
# the coarse level's relief, slope contrast and slope spreads (see rules/coarse.yaml), the
# share of the crest length on scarps (ridges level) and the fitted crater rims per km²
# (segments level); the starting point of `python -m ilp.sim.calibrate --extractor full`.
#
# The same three kinds of ground as the coarse rule base (plains; cratered plains: relief
# and a high slope contrast; rugged ground: relief and a low contrast), each with its own
# rule. The deeper levels' features enter every rule's fitted consequent (first order):
# scarps (one flank well above the other: valley sides, crater walls cut into a slope) and
# the density of the craters the rims were fitted to tell frames of one kind apart.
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
  scarp_share:
    any: [trapezoid, 0, 0, 1, 1]
  crater_density_per_km2:
    any: [trapezoid, 0, 0, 1e6, 1e6]
rules:
  - IF relief_log IS low THEN 0.15
  - IF relief_log IS high AND slope_contrast IS high THEN 0.85
  - IF relief_log IS high AND slope_contrast IS low THEN 0.75
