# Richness: a Takagi–Sugeno system on the features of every level
# (ilp.onboard.science.assess.science_features, the image's too)
# calibrated against the truth science score (ilp.sim.science.truth_science;
# docs/science-truth.md).
# Made 2026-12-13 18:10 UTC by:
#   python -m ilp.sim.calibrate --extractor full --train mars-default-s1 mars-default-s2 mars-default-s6 mars-default-s7 mars-cratered-plain-s1 mars-cratered-plain-s2 mars-cratered-plain-s6 mars-cratered-plain-s7 mars-smooth-plain-s1 mars-smooth-plain-s2 mars-smooth-plain-s6 mars-smooth-plain-s7 --test mars-default-s3 mars-default-s4 mars-default-s8 mars-default-s9 mars-cratered-plain-s3 mars-cratered-plain-s4 mars-cratered-plain-s8 mars-cratered-plain-s9 mars-smooth-plain-s3 mars-smooth-plain-s4 mars-smooth-plain-s8 mars-smooth-plain-s9 --out richness-full.yaml
# starting from the hand rule base ilp/data/science/rules/full.yaml (consequents, then memberships)
# Flights (ilp fly SCENARIO --seed N --frames N --out RUN):
#   mars-default-s1 = scenarios/mars-default.yaml seed 1, 70 frames
#   mars-default-s2 = scenarios/mars-default.yaml seed 2, 70 frames
#   mars-default-s6 = scenarios/mars-default.yaml seed 6, 70 frames
#   mars-default-s7 = scenarios/mars-default.yaml seed 7, 70 frames
#   mars-cratered-plain-s1 = scenarios/mars-cratered-plain.yaml seed 1, 70 frames
#   mars-cratered-plain-s2 = scenarios/mars-cratered-plain.yaml seed 2, 70 frames
#   mars-cratered-plain-s6 = scenarios/mars-cratered-plain.yaml seed 6, 70 frames
#   mars-cratered-plain-s7 = scenarios/mars-cratered-plain.yaml seed 7, 70 frames
#   mars-smooth-plain-s1 = scenarios/mars-smooth-plain.yaml seed 1, 70 frames
#   mars-smooth-plain-s2 = scenarios/mars-smooth-plain.yaml seed 2, 70 frames
#   mars-smooth-plain-s6 = scenarios/mars-smooth-plain.yaml seed 6, 70 frames
#   mars-smooth-plain-s7 = scenarios/mars-smooth-plain.yaml seed 7, 70 frames
#   mars-default-s3 = scenarios/mars-default.yaml seed 3, 70 frames
#   mars-default-s4 = scenarios/mars-default.yaml seed 4, 70 frames
#   mars-default-s8 = scenarios/mars-default.yaml seed 8, 70 frames
#   mars-default-s9 = scenarios/mars-default.yaml seed 9, 70 frames
#   mars-cratered-plain-s3 = scenarios/mars-cratered-plain.yaml seed 3, 70 frames
#   mars-cratered-plain-s4 = scenarios/mars-cratered-plain.yaml seed 4, 70 frames
#   mars-cratered-plain-s8 = scenarios/mars-cratered-plain.yaml seed 8, 70 frames
#   mars-cratered-plain-s9 = scenarios/mars-cratered-plain.yaml seed 9, 70 frames
#   mars-smooth-plain-s3 = scenarios/mars-smooth-plain.yaml seed 3, 70 frames
#   mars-smooth-plain-s4 = scenarios/mars-smooth-plain.yaml seed 4, 70 frames
#   mars-smooth-plain-s8 = scenarios/mars-smooth-plain.yaml seed 8, 70 frames
#   mars-smooth-plain-s9 = scenarios/mars-smooth-plain.yaml seed 9, 70 frames
# Training: 840 frames of 12 flights; skipped {'not_localised': 0, 'dem_sparse': 0, 'features_nan': 0}.
# Held out: 840 frames of 12 flights; skipped {'not_localised': 0, 'dem_sparse': 0, 'features_nan': 0}.
# Spearman rho on the held-out frames: fitted 0.960, hand rule base 0.842;
#   per held-out flight (fitted): mars-default-s3 0.899, mars-default-s4 0.752, mars-default-s8 0.886, mars-default-s9 0.719, mars-cratered-plain-s3 0.952, mars-cratered-plain-s4 0.938, mars-cratered-plain-s8 0.961, mars-cratered-plain-s9 0.964, mars-smooth-plain-s3 0.826, mars-smooth-plain-s4 0.868, mars-smooth-plain-s8 0.867, mars-smooth-plain-s9 0.780.
# Training: rho fitted 0.952, hand 0.860; RMS residual 0.0283.
# The output is clipped to [0, 1] by its user (first-order consequents can overshoot).
tnorm: min
default: 0.0
inputs:
  relief_log:
    low: [trapezoid, -0.0827816, -0.0827816, 1.20492, 1.48974]
    high: [trapezoid, 1.32725, 1.61802, 4.91802, 4.91802]
  slope_contrast:
    low: [trapezoid, -0.00373747, -0.00373747, 2.38731, 3.18594]
    high: [trapezoid, 2.38436, 3.18273, 99.9827, 99.9827]
  slope_std_deg:
    any: [trapezoid, 0.0, 1e-10, 90.0, 90.0]
  slope_std_wide_deg:
    any: [trapezoid, 0.0, 1e-10, 90.0, 90.0]
  scarp_share:
    any: [trapezoid, 0.0, 1e-10, 1.0, 1.0]
  crater_density_per_km2:
    any: [trapezoid, 0.0, 1e-10, 1000000.0, 1000000.0]
rules:
  - "IF relief_log IS low THEN 0.0577011 + 0.0101639 * relief_log + 0.00115584 * slope_contrast + 0.0292307 * slope_std_deg + 0.0118464 * slope_std_wide_deg + 0.0896269 * scarp_share + 0.00261851 * crater_density_per_km2"
  - "IF relief_log IS high AND slope_contrast IS high THEN 0.531179 + 0.130401 * relief_log - 0.0107213 * slope_contrast + 0.0176406 * slope_std_deg + 1.82478e-05 * slope_std_wide_deg - 0.128974 * scarp_share - 0.0012153 * crater_density_per_km2"
  - "IF relief_log IS high AND slope_contrast IS low THEN -0.111022 + 0.143859 * relief_log + 0.0673852 * slope_contrast + 0.0970678 * slope_std_deg - 0.0484438 * slope_std_wide_deg - 0.0980727 * scarp_share + 0.00033429 * crater_density_per_km2"
