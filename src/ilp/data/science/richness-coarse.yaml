# Richness: a Takagi–Sugeno system on the coarse DEM features
# (ilp.onboard.science.features.coarse_features)
# calibrated against the truth science score (ilp.sim.science.truth_science;
# docs/science-truth.md).
# Made 2026-12-13 13:49 UTC by:
#   python -m ilp.sim.calibrate --extractor coarse --train mars-default-s1 mars-cratered-plain-s1 mars-smooth-plain-s1 mars-default-s2 mars-cratered-plain-s2 mars-smooth-plain-s2 --test mars-default-s3 mars-cratered-plain-s3 mars-smooth-plain-s3 mars-default-s4 mars-cratered-plain-s4 mars-smooth-plain-s4 --out richness-coarse.yaml
# starting from the hand rule base ilp/data/science/rules/coarse.yaml (consequents, then memberships)
# Flights (ilp fly SCENARIO --seed N --frames N --out RUN):
#   mars-default-s1 = scenarios/mars-default.yaml seed 1, 70 frames
#   mars-cratered-plain-s1 = scenarios/mars-cratered-plain.yaml seed 1, 70 frames
#   mars-smooth-plain-s1 = scenarios/mars-smooth-plain.yaml seed 1, 70 frames
#   mars-default-s2 = scenarios/mars-default.yaml seed 2, 70 frames
#   mars-cratered-plain-s2 = scenarios/mars-cratered-plain.yaml seed 2, 70 frames
#   mars-smooth-plain-s2 = scenarios/mars-smooth-plain.yaml seed 2, 70 frames
#   mars-default-s3 = scenarios/mars-default.yaml seed 3, 70 frames
#   mars-cratered-plain-s3 = scenarios/mars-cratered-plain.yaml seed 3, 70 frames
#   mars-smooth-plain-s3 = scenarios/mars-smooth-plain.yaml seed 3, 70 frames
#   mars-default-s4 = scenarios/mars-default.yaml seed 4, 70 frames
#   mars-cratered-plain-s4 = scenarios/mars-cratered-plain.yaml seed 4, 70 frames
#   mars-smooth-plain-s4 = scenarios/mars-smooth-plain.yaml seed 4, 70 frames
# Training: 420 frames of 6 flights; skipped {'not_localised': 0, 'dem_sparse': 0, 'features_nan': 0}.
# Held out: 420 frames of 6 flights; skipped {'not_localised': 0, 'dem_sparse': 0, 'features_nan': 0}.
# Spearman rho on the held-out frames: fitted 0.922, hand rule base 0.913;
#   per held-out flight (fitted): mars-default-s3 0.687, mars-cratered-plain-s3 0.940, mars-smooth-plain-s3 0.799, mars-default-s4 0.302, mars-cratered-plain-s4 0.894, mars-smooth-plain-s4 0.859.
# Training: rho fitted 0.966, hand 0.927; RMS residual 0.0214.
# The output is clipped to [0, 1] by its user (first-order consequents can overshoot).
tnorm: min
default: 0.0
inputs:
  slope_std_deg:
    low: [trapezoid, -0.00839334, -0.00839334, 1.97489, 3.97492]
    medium: [triangle, 2.01009, 5.01548, 8.0174]
    high: [trapezoid, 4.99796, 7.99969, 89.9997, 89.9997]
  relief_log:
    low: [trapezoid, 0.00117154, 0.00308965, 1.20411, 1.60555]
    medium: [triangle, 1.19353, 1.78095, 2.28106]
    high: [trapezoid, 1.79121, 2.3017, 5.0017, 5.0017]
  slope_std_wide_deg:
    low: [trapezoid, 0.00135105, 0.00270211, 0.504053, 1.50435]
    medium: [triangle, 0.503546, 1.50494, 4.00494]
    high: [trapezoid, 1.5, 4.0, 90.0, 90.0]
  slope_contrast:
    low: [trapezoid, -0.0242549, -0.0238452, 1.73269, 2.43248]
    high: [trapezoid, 1.89948, 2.61193, 100.112, 100.112]
rules:
  - "IF slope_std_deg IS low AND relief_log IS low THEN -1.61352 + 0.316358 * slope_std_deg + 0.371944 * relief_log - 0.216776 * slope_std_wide_deg + 0.180946 * slope_contrast"
  - "IF slope_std_deg IS low AND relief_log IS medium THEN -2.00435 + 0.838255 * slope_std_deg + 0.445205 * relief_log - 1.02343 * slope_std_wide_deg - 0.497969 * slope_contrast"
  - "IF slope_std_wide_deg IS low AND relief_log IS low THEN 1.60428 - 0.274035 * slope_std_deg - 0.276925 * relief_log + 0.224553 * slope_std_wide_deg - 0.117194 * slope_contrast"
  - "IF slope_std_wide_deg IS medium AND relief_log IS low THEN -0.147989 - 0.321551 * slope_std_deg + 0.0195808 * relief_log + 0.289266 * slope_std_wide_deg + 0.569191 * slope_contrast"
  - "IF slope_std_deg IS medium THEN -1.24651 + 0.487029 * slope_std_deg + 0.27137 * relief_log - 0.347721 * slope_std_wide_deg - 0.167633 * slope_contrast"
  - "IF slope_std_deg IS high THEN -1.80966 + 0.38104 * slope_std_deg + 0.640635 * relief_log - 0.282576 * slope_std_wide_deg - 0.155454 * slope_contrast"
  - "IF relief_log IS high AND slope_contrast IS low THEN 0.437181 - 0.462324 * slope_std_deg + 0.0101594 * relief_log + 0.314833 * slope_std_wide_deg + 1.0376 * slope_contrast"
  - "IF relief_log IS medium AND slope_contrast IS high THEN 2.75433 - 0.292479 * slope_std_deg - 0.778067 * relief_log + 0.349292 * slope_std_wide_deg + 0.138082 * slope_contrast"
  - "IF relief_log IS high AND slope_contrast IS high THEN 3.57316 - 0.358782 * slope_std_deg - 0.760589 * relief_log + 0.311635 * slope_std_wide_deg + 0.145711 * slope_contrast"
