# The hand-written rule base over every level of the assessment (ilp.onboard.science.assess):
# the coarse level's slope spread and relief (see rules/coarse.yaml), the ridges' crest
# prominence (rims, scarps and wrinkle ridges standing above their flanks, m), the share of
# the tile inside fitted crater rims, and the length of channel traced per km². The starting
# point of `python -m ilp.sim.calibrate --extractor full`.
#
# What a science team asks for first: landforms (crater rims, channels, scarps) and relief
# that is varied (walls next to flats), before uniform ground.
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
  ridge_prominence_m:
    low: [trapezoid, 0, 0, 3, 8]
    medium: [triangle, 3, 10, 20]
    high: [trapezoid, 10, 20, 1000, 1000]
  crater_area_share:
    low: [trapezoid, 0, 0, 0.05, 0.15]
    high: [trapezoid, 0.05, 0.15, 1, 1]
  channel_density_km_per_km2:
    low: [trapezoid, 0, 0, 0.2, 0.5]
    high: [trapezoid, 0.2, 0.5, 100, 100]
rules:
  # Flat, gentle ground.
  - IF slope_std_deg IS low AND relief_log IS low THEN 0.1
  - IF slope_std_deg IS low AND relief_log IS medium THEN 0.3
  # Flats and walls side by side.
  - IF slope_std_deg IS medium THEN 0.55
  - IF slope_std_deg IS high THEN 0.8
  # Crests standing well above their flanks: fresh rims, scarps, wrinkle ridges.
  - IF ridge_prominence_m IS low AND relief_log IS low THEN 0.1
  - IF ridge_prominence_m IS medium THEN 0.5
  - IF ridge_prominence_m IS high THEN 0.8
  # Craters over much of the frame; channels across it.
  - IF crater_area_share IS high AND relief_log IS medium THEN 0.7
  - IF channel_density_km_per_km2 IS high AND relief_log IS medium THEN 0.7
