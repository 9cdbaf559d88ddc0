# Richness from the coarse level: a hand-written first rule base (not yet calibrated against
# the simulator's truth science score; that calibration replaces it).
tnorm: min
inputs:
  relief_m:
    low: [trapezoid, 0, 0, 20, 80]
    high: [trapezoid, 20, 80, 1000, 1000]
  slope_mean_deg:
    low: [trapezoid, 0, 0, 2, 8]
    high: [trapezoid, 2, 8, 90, 90]
  share_pit:
    low: [trapezoid, 0, 0, 0.02, 0.08]
    high: [trapezoid, 0.02, 0.08, 1, 1]
rules:
  - IF relief_m IS low AND slope_mean_deg IS low THEN 0.1
  - IF relief_m IS high AND slope_mean_deg IS low THEN 0.5
  - IF relief_m IS low AND slope_mean_deg IS high THEN 0.4
  - IF relief_m IS high AND slope_mean_deg IS high THEN 0.8
  - IF share_pit IS high THEN 0.9
  - IF share_pit IS low THEN 0.3
