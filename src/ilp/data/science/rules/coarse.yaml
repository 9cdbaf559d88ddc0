# The hand-written rule base over the coarse level (ilp.onboard.science.features): relief_log
# (log10(1 + relief in m)), slope_std_deg (the spread of the slopes), slope_std_wide_deg (the
# same on a grid four times coarser) and slope_contrast (their 90th percentile over their
# median); the starting point of
# `python -m ilp.sim.calibrate --extractor coarse`.
#
# A spread of slopes means flats and steep walls side by side; a high contrast is steep walls
# on a gentle background (craters, channels in a plain), a low one uniform slopes (rolling
# hills). Terms as on Mars at a frame of a few km: relief_log 1.2 is 15 m, 1.8 is 60 m, 2.3 is
# 200 m.
tnorm: min
default: 0.0
inputs:
  slope_std_deg:
    low: [trapezoid, 0, 0, 2, 4]
    medium: [triangle, 2, 5, 8]
    high: [trapezoid, 5, 8, 90, 90]
  relief_log:
    low: [trapezoid, 0, 0, 1.2, 1.6]
    medium: [triangle, 1.2, 1.8, 2.3]
    high: [trapezoid, 1.8, 2.3, 5, 5]
  slope_std_wide_deg:
    low: [trapezoid, 0, 0, 0.5, 1.5]
    medium: [triangle, 0.5, 1.5, 4]
    high: [trapezoid, 1.5, 4, 90, 90]
  slope_contrast:
    low: [trapezoid, 0, 0, 1.8, 2.5]
    high: [trapezoid, 1.8, 2.5, 100, 100]
rules:
  # Flat, gentle ground.
  - IF slope_std_deg IS low AND relief_log IS low THEN 0.1
  - IF slope_std_deg IS low AND relief_log IS medium THEN 0.3
  # Plains: the relief's own slopes, seen on a coarser grid than the DEM's noise.
  - IF slope_std_wide_deg IS low AND relief_log IS low THEN 0.05
  - IF slope_std_wide_deg IS medium AND relief_log IS low THEN 0.2
  # Flats and walls side by side.
  - IF slope_std_deg IS medium THEN 0.55
  - IF slope_std_deg IS high THEN 0.8
  # Uplands: relief, uniform slopes.
  - IF relief_log IS high AND slope_contrast IS low THEN 0.65
  # Craters or channels in a plain: walls on a gentle background.
  - IF relief_log IS medium AND slope_contrast IS high THEN 0.8
  - IF relief_log IS high AND slope_contrast IS high THEN 0.9
