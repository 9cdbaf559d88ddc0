# Richness: a Takagi–Sugeno system on the coarse DEM features
# (ilp.onboard.science.features.coarse_features)
# calibrated against the truth science score (ilp.sim.science.truth_science;
# docs/science-truth.md).
# Made 2026-12-13 16:13 UTC by:
#   python -m ilp.sim.calibrate --extractor coarse --train mars-default-s1 mars-cratered-plain-s1 mars-smooth-plain-s1 mars-default-s2 mars-cratered-plain-s2 mars-smooth-plain-s2 mars-default-s6 mars-cratered-plain-s6 mars-smooth-plain-s6 mars-default-s7 mars-cratered-plain-s7 mars-smooth-plain-s7 --test mars-default-s3 mars-cratered-plain-s3 mars-smooth-plain-s3 mars-default-s4 mars-cratered-plain-s4 mars-smooth-plain-s4 mars-default-s8 mars-cratered-plain-s8 mars-smooth-plain-s8 mars-default-s9 mars-cratered-plain-s9 mars-smooth-plain-s9 --out richness-coarse.yaml
# starting from the hand rule base ilp/data/science/rules/coarse.yaml (consequents, then memberships)
# Flights (ilp fly SCENARIO --seed N --frames N --out RUN):
#   mars-default-s1 = scenarios/mars-default.yaml seed 1, 70 frames
#   mars-cratered-plain-s1 = scenarios/mars-cratered-plain.yaml seed 1, 70 frames
#   mars-smooth-plain-s1 = scenarios/mars-smooth-plain.yaml seed 1, 70 frames
#   mars-default-s2 = scenarios/mars-default.yaml seed 2, 70 frames
#   mars-cratered-plain-s2 = scenarios/mars-cratered-plain.yaml seed 2, 70 frames
#   mars-smooth-plain-s2 = scenarios/mars-smooth-plain.yaml seed 2, 70 frames
#   mars-default-s6 = scenarios/mars-default.yaml seed 6, 70 frames
#   mars-cratered-plain-s6 = scenarios/mars-cratered-plain.yaml seed 6, 70 frames
#   mars-smooth-plain-s6 = scenarios/mars-smooth-plain.yaml seed 6, 70 frames
#   mars-default-s7 = scenarios/mars-default.yaml seed 7, 70 frames
#   mars-cratered-plain-s7 = scenarios/mars-cratered-plain.yaml seed 7, 70 frames
#   mars-smooth-plain-s7 = scenarios/mars-smooth-plain.yaml seed 7, 70 frames
#   mars-default-s3 = scenarios/mars-default.yaml seed 3, 70 frames
#   mars-cratered-plain-s3 = scenarios/mars-cratered-plain.yaml seed 3, 70 frames
#   mars-smooth-plain-s3 = scenarios/mars-smooth-plain.yaml seed 3, 70 frames
#   mars-default-s4 = scenarios/mars-default.yaml seed 4, 70 frames
#   mars-cratered-plain-s4 = scenarios/mars-cratered-plain.yaml seed 4, 70 frames
#   mars-smooth-plain-s4 = scenarios/mars-smooth-plain.yaml seed 4, 70 frames
#   mars-default-s8 = scenarios/mars-default.yaml seed 8, 70 frames
#   mars-cratered-plain-s8 = scenarios/mars-cratered-plain.yaml seed 8, 70 frames
#   mars-smooth-plain-s8 = scenarios/mars-smooth-plain.yaml seed 8, 70 frames
#   mars-default-s9 = scenarios/mars-default.yaml seed 9, 70 frames
#   mars-cratered-plain-s9 = scenarios/mars-cratered-plain.yaml seed 9, 70 frames
#   mars-smooth-plain-s9 = scenarios/mars-smooth-plain.yaml seed 9, 70 frames
# Training: 840 frames of 12 flights; skipped {'not_localised': 0, 'dem_sparse': 0, 'features_nan': 0}.
# Held out: 840 frames of 12 flights; skipped {'not_localised': 0, 'dem_sparse': 0, 'features_nan': 0}.
# Spearman rho on the held-out frames: fitted 0.957, hand rule base 0.842;
#   per held-out flight (fitted): mars-default-s3 0.877, mars-cratered-plain-s3 0.932, mars-smooth-plain-s3 0.803, mars-default-s4 0.695, mars-cratered-plain-s4 0.923, mars-smooth-plain-s4 0.845, mars-default-s8 0.854, mars-cratered-plain-s8 0.937, mars-smooth-plain-s8 0.859, mars-default-s9 0.724, mars-cratered-plain-s9 0.963, mars-smooth-plain-s9 0.787.
# Training: rho fitted 0.963, hand 0.860; RMS residual 0.0241.
# The output is clipped to [0, 1] by its user (first-order consequents can overshoot).
tnorm: min
default: 0.0
inputs:
  relief_log:
    low: [trapezoid, -2.35123, 0.440112, 1.05032, 2.33168]
    high: [trapezoid, 1.34595, 1.50541, 188.297, 375.891]
  slope_contrast:
    low: [trapezoid, -6.43308, -4.68703, -3.48683, 3.85702]
    high: [trapezoid, 1.57284, 1.80726, 98.6073, 98.6073]
  slope_std_deg:
    any: [trapezoid, 0.0, 1e-10, 90.0, 90.0]
  slope_std_wide_deg:
    any: [trapezoid, 0.0, 1e-10, 90.0, 90.0]
rules:
  - "IF relief_log IS low THEN 0.0856329 + 0.0365978 * relief_log - 0.0166985 * slope_contrast + 0.0342375 * slope_std_deg + 0.00374425 * slope_std_wide_deg"
  - "IF relief_log IS high AND slope_contrast IS high THEN 1.27867 - 0.247392 * relief_log + 0.0130194 * slope_contrast + 0.00885978 * slope_std_deg + 0.0132441 * slope_std_wide_deg"
  - "IF relief_log IS high AND slope_contrast IS low THEN -4.82566 + 1.22548 * relief_log + 0.714281 * slope_contrast + 0.30815 * slope_std_deg - 0.213855 * slope_std_wide_deg"
