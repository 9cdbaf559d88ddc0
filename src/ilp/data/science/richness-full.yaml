# Richness: a Takagi–Sugeno system on the features of every level
# (ilp.onboard.science.assess.science_features, the image's too)
# calibrated against the truth science score (ilp.sim.science.truth_science;
# docs/science-truth.md).
# Made 2026-12-13 16:17 UTC by:
#   python -m ilp.sim.calibrate --extractor full --train mars-default-s1 mars-cratered-plain-s1 mars-smooth-plain-s1 mars-default-s2 mars-cratered-plain-s2 mars-smooth-plain-s2 mars-default-s6 mars-cratered-plain-s6 mars-smooth-plain-s6 mars-default-s7 mars-cratered-plain-s7 mars-smooth-plain-s7 --test mars-default-s3 mars-cratered-plain-s3 mars-smooth-plain-s3 mars-default-s4 mars-cratered-plain-s4 mars-smooth-plain-s4 mars-default-s8 mars-cratered-plain-s8 mars-smooth-plain-s8 mars-default-s9 mars-cratered-plain-s9 mars-smooth-plain-s9 --out richness-full.yaml
# starting from the hand rule base ilp/data/science/rules/full.yaml (consequents, then memberships)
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
# Spearman rho on the held-out frames: fitted 0.959, hand rule base 0.842;
#   per held-out flight (fitted): mars-default-s3 0.907, mars-cratered-plain-s3 0.947, mars-smooth-plain-s3 0.782, mars-default-s4 0.747, mars-cratered-plain-s4 0.934, mars-smooth-plain-s4 0.844, mars-default-s8 0.880, mars-cratered-plain-s8 0.964, mars-smooth-plain-s8 0.870, mars-default-s9 0.741, mars-cratered-plain-s9 0.948, mars-smooth-plain-s9 0.746.
# Training: rho fitted 0.951, hand 0.860; RMS residual 0.0276.
# The output is clipped to [0, 1] by its user (first-order consequents can overshoot).
tnorm: min
default: 0.0
inputs:
  relief_log:
    low: [trapezoid, -0.105202, -0.104197, 1.15416, 1.43421]
    high: [trapezoid, 1.31225, 1.60214, 4.90214, 4.90214]
  slope_contrast:
    low: [trapezoid, -0.00376037, -0.00376037, 2.38723, 3.18588]
    high: [trapezoid, 2.38397, 3.18231, 99.9823, 99.9823]
  slope_std_deg:
    any: [trapezoid, 0.0, 1e-10, 90.0, 90.0]
  slope_std_wide_deg:
    any: [trapezoid, 0.0, 1e-10, 90.0, 90.0]
  scarp_share:
    any: [trapezoid, 0.0, 1e-10, 1.0, 1.0]
  crater_density_per_km2:
    any: [trapezoid, 0.0, 1e-10, 1000000.0, 1000000.0]
rules:
  - "IF relief_log IS low THEN 0.139471 - 0.00106524 * relief_log - 0.0233062 * slope_contrast + 0.0315935 * slope_std_deg + 0.0095701 * slope_std_wide_deg + 0.137583 * scarp_share - 0.000250856 * crater_density_per_km2"
  - "IF relief_log IS high AND slope_contrast IS high THEN 0.549294 + 0.123083 * relief_log - 0.0103688 * slope_contrast + 0.0201628 * slope_std_deg - 0.00186901 * slope_std_wide_deg - 0.13651 * scarp_share - 0.00198297 * crater_density_per_km2"
  - "IF relief_log IS high AND slope_contrast IS low THEN -0.0492585 + 0.112126 * relief_log + 0.0991155 * slope_contrast + 0.0967764 * slope_std_deg - 0.0501218 * slope_std_wide_deg - 0.11189 * scarp_share - 0.00688259 * crater_density_per_km2"
