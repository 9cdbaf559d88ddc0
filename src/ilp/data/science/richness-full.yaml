# Richness: a Takagi–Sugeno system on the features of every level
# (ilp.onboard.science.assess.science_features, the image's too)
# calibrated against the truth science score (ilp.sim.science.truth_science;
# docs/science-truth.md).
# Made 2026-12-13 13:57 UTC by:
#   python -m ilp.sim.calibrate --extractor full --train mars-default-s1 mars-cratered-plain-s1 mars-smooth-plain-s1 mars-default-s2 mars-cratered-plain-s2 mars-smooth-plain-s2 --test mars-default-s3 mars-cratered-plain-s3 mars-smooth-plain-s3 mars-default-s4 mars-cratered-plain-s4 mars-smooth-plain-s4 --out richness-full.yaml
# starting from the hand rule base ilp/data/science/rules/full.yaml (consequents, then memberships)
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
# Spearman rho on the held-out frames: fitted 0.933, hand rule base 0.782;
#   per held-out flight (fitted): mars-default-s3 0.797, mars-cratered-plain-s3 0.903, mars-smooth-plain-s3 0.748, mars-default-s4 0.829, mars-cratered-plain-s4 0.845, mars-smooth-plain-s4 0.737.
# Training: rho fitted 0.967, hand 0.801; RMS residual 0.0220.
# The output is clipped to [0, 1] by its user (first-order consequents can overshoot).
tnorm: min
default: 0.0
inputs:
  slope_std_deg:
    low: [trapezoid, 0.016638, 0.0354015, 2.04981, 4.06022]
    medium: [triangle, 2.00505, 4.91219, 7.85609]
    high: [trapezoid, 4.99955, 7.9645, 89.9645, 89.9645]
  relief_log:
    low: [trapezoid, -0.00695141, -0.00506972, 1.18635, 1.59057]
    medium: [triangle, 1.08792, 1.83219, 2.56647]
    high: [trapezoid, 1.8, 2.3, 5.0, 5.0]
  ridge_prominence_m:
    low: [trapezoid, 2.88626e-17, 9.99998e-11, 3.0, 8.0]
    medium: [triangle, 3.10834, 10.2286, 19.8828]
    high: [trapezoid, 9.98404, 20.0409, 1000.04, 1000.04]
  crater_area_share:
    low: [trapezoid, 3.26158e-16, 1e-10, 0.05, 0.15]
    high: [trapezoid, 0.128647, 0.205626, 1.05563, 1.05563]
  channel_density_km_per_km2:
    low: [trapezoid, -9.68543e-17, 9.99998e-11, 0.2, 0.5]
    high: [trapezoid, 0.0507655, 0.467427, 99.9674, 99.9674]
rules:
  - "IF slope_std_deg IS low AND relief_log IS low THEN 0.659181 + 0.51392 * slope_std_deg - 0.225178 * relief_log - 0.570205 * ridge_prominence_m - 2.24083 * crater_area_share - 0.126585 * channel_density_km_per_km2"
  - "IF slope_std_deg IS low AND relief_log IS medium THEN -2.74416 + 0.575865 * slope_std_deg + 0.382671 * relief_log - 1.15667 * ridge_prominence_m + 5.89713 * crater_area_share - 0.0906095 * channel_density_km_per_km2"
  - "IF slope_std_deg IS medium THEN -0.784989 + 0.410964 * slope_std_deg - 0.1356 * relief_log - 0.136776 * ridge_prominence_m + 0.462044 * crater_area_share + 0.0879973 * channel_density_km_per_km2"
  - "IF slope_std_deg IS high THEN 0.556987 + 0.391434 * slope_std_deg - 0.81618 * relief_log - 0.108867 * ridge_prominence_m + 0.232478 * crater_area_share + 0.102091 * channel_density_km_per_km2"
  - "IF ridge_prominence_m IS low AND relief_log IS low THEN -0.393459 - 0.465724 * slope_std_deg + 0.214751 * relief_log + 0.668516 * ridge_prominence_m + 1.74599 * crater_area_share + 0.114151 * channel_density_km_per_km2"
  - "IF ridge_prominence_m IS medium THEN -0.204645 - 0.295943 * slope_std_deg + 0.820418 * relief_log + 0.132848 * ridge_prominence_m + 1.32671 * crater_area_share - 0.23874 * channel_density_km_per_km2"
  - "IF ridge_prominence_m IS high THEN 0.20758 - 0.291695 * slope_std_deg + 0.868466 * relief_log + 0.107436 * ridge_prominence_m - 0.155884 * crater_area_share - 0.262521 * channel_density_km_per_km2"
  - "IF crater_area_share IS high AND relief_log IS medium THEN 1.74075 - 0.212346 * slope_std_deg + 0.300263 * relief_log + 0.0419462 * ridge_prominence_m - 1.34785 * crater_area_share + 0.237892 * channel_density_km_per_km2"
  - "IF channel_density_km_per_km2 IS high AND relief_log IS medium THEN -0.686394 + 0.0362353 * slope_std_deg + 0.538575 * relief_log + 0.0176203 * ridge_prominence_m + 0.0702683 * crater_area_share + 0.0150232 * channel_density_km_per_km2"
