# Richness: a Takagi–Sugeno system on the coarse DEM features
# (ilp.onboard.science.features.coarse_features, plus the slope statistics of ilp.sim.calibrate.relief_extractor)
# calibrated against the truth science score (ilp.sim.science.truth_science;
# docs/science-truth.md).
# Made 2026-12-13 13:30 UTC by:
#   python -m ilp.sim.calibrate --extractor coarse+relief --train mars-default-s1 mars-cratered-plain-s1 mars-smooth-plain-s1 mars-default-s2 mars-cratered-plain-s2 mars-smooth-plain-s2 --test mars-default-s3 mars-cratered-plain-s3 mars-smooth-plain-s3 mars-default-s4 mars-cratered-plain-s4 mars-smooth-plain-s4 --out richness-coarse-plus.yaml
# starting from the hand rule base ilp/data/science/richness-coarse-plus-rules.yaml (consequents, then memberships)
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
# Spearman rho on the held-out frames: fitted 0.918, hand rule base 0.912;
#   per held-out flight (fitted): mars-default-s3 0.692, mars-cratered-plain-s3 0.945, mars-smooth-plain-s3 0.739, mars-default-s4 0.452, mars-cratered-plain-s4 0.948, mars-smooth-plain-s4 0.807.
# Training: rho fitted 0.971, hand 0.934; RMS residual 0.0202.
# The output is clipped to [0, 1] by its user (first-order consequents can overshoot).
tnorm: min
default: 0.0
inputs:
  slope_std_deg:
    low: [trapezoid, 0.382149, 0.388201, 2.65966, 3.54553]
    medium: [triangle, 1.97433, 5.91387, 8.19701]
    high: [trapezoid, 5.45245, 7.44524, 90.4451, 91.955]
  relief_log:
    low: [trapezoid, -5.72234, -1.26747, 1.84195, 2.22278]
    medium: [triangle, 1.0794, 1.83295, 2.49147]
    high: [trapezoid, 1.85284, 2.3635, 4.76702, 5.35588]
  slope_contrast:
    low: [trapezoid, 0.349612, 1.82127, 2.0839, 2.46191]
    high: [trapezoid, 1.90929, 2.46756, 99.0521, 99.803]
rules:
  - "IF slope_std_deg IS low AND relief_log IS low THEN -0.125194 + 0.0913579 * slope_std_deg + 0.0615153 * relief_log + 0.0150429 * slope_contrast"
  - "IF slope_std_deg IS low AND relief_log IS medium THEN -0.195253 + 0.163029 * slope_std_deg - 0.664635 * relief_log + 0.0452473 * slope_contrast"
  - "IF slope_std_deg IS medium THEN -0.643285 + 0.32422 * slope_std_deg - 0.346964 * relief_log + 0.00944987 * slope_contrast"
  - "IF slope_std_deg IS high THEN -1.37247 + 0.203154 * slope_std_deg + 0.0875211 * relief_log + 0.0665467 * slope_contrast"
  - "IF relief_log IS high AND slope_contrast IS low THEN -0.00700825 - 0.129633 * slope_std_deg + 0.459729 * relief_log + 0.417046 * slope_contrast"
  - "IF relief_log IS medium AND slope_contrast IS high THEN 0.724715 + 0.00993614 * slope_std_deg + 0.336413 * relief_log - 0.121208 * slope_contrast"
  - "IF relief_log IS high AND slope_contrast IS high THEN 1.99046 - 0.134108 * slope_std_deg + 0.0847721 * relief_log - 0.0374459 * slope_contrast"
