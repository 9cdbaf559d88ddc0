# Richness: a Takagi–Sugeno system on the features of every level
# (ilp.onboard.science.assess.science_features, the image's too)
# calibrated against the truth science score (ilp.sim.science.truth_science;
# docs/science-truth.md).
# Made 2026-12-13 14:48 UTC by:
#   python -m ilp.sim.calibrate --extractor full --within 5 --train mars-default-s1 mars-cratered-plain-s1 mars-smooth-plain-s1 mars-default-s2 mars-cratered-plain-s2 mars-smooth-plain-s2 --test mars-default-s3 mars-cratered-plain-s3 mars-smooth-plain-s3 mars-default-s4 mars-cratered-plain-s4 mars-smooth-plain-s4 --out richness-full.yaml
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
# Spearman rho on the held-out frames: fitted 0.941, hand rule base 0.782;
#   per held-out flight (fitted): mars-default-s3 0.809, mars-cratered-plain-s3 0.907, mars-smooth-plain-s3 0.796, mars-default-s4 0.870, mars-cratered-plain-s4 0.882, mars-smooth-plain-s4 0.749.
# Training: rho fitted 0.965, hand 0.801; RMS residual 0.0221.
# The output is clipped to [0, 1] by its user (first-order consequents can overshoot).
tnorm: min
default: 0.0
inputs:
  slope_std_deg:
    low: [trapezoid, 0.0525205, 0.105041, 2.15461, 4.58556]
    medium: [triangle, 1.954, 4.84064, 7.88102]
    high: [trapezoid, 5.26102, 7.95224, 89.9522, 89.9522]
  relief_log:
    low: [trapezoid, 0.0535596, 0.111381, 1.36633, 1.58542]
    medium: [triangle, 1.05643, 1.84248, 2.57894]
    high: [trapezoid, 1.8, 2.3, 5.0, 5.0]
  ridge_prominence_m:
    low: [trapezoid, 1.11459e-05, 1.28202e-05, 3.00004, 8.00006]
    medium: [triangle, 2.70745, 11.5262, 20.0522]
    high: [trapezoid, 10.1697, 20.1187, 1000.12, 1000.12]
  crater_area_share:
    low: [trapezoid, -2.17416e-14, 1.00004e-10, 0.05, 0.15]
    high: [trapezoid, 0.128316, 0.202528, 1.05253, 1.05253]
  channel_density_km_per_km2:
    low: [trapezoid, -6.40133e-15, 1.00041e-10, 0.2, 0.5]
    high: [trapezoid, 0.0536298, 0.482718, 99.9827, 99.9827]
rules:
  - "IF slope_std_deg IS low AND relief_log IS low THEN 0.987921 + 0.452087 * slope_std_deg - 0.796657 * relief_log - 0.383295 * ridge_prominence_m - 1.40584 * crater_area_share + 0.184011 * channel_density_km_per_km2"
  - "IF slope_std_deg IS low AND relief_log IS medium THEN -1.76983 + 0.490761 * slope_std_deg + 0.129802 * relief_log - 1.22475 * ridge_prominence_m + 4.87826 * crater_area_share - 0.0360491 * channel_density_km_per_km2"
  - "IF slope_std_deg IS medium THEN -1.05523 + 0.408293 * slope_std_deg + 0.0466955 * relief_log - 0.176535 * ridge_prominence_m + 1.11251 * crater_area_share + 0.334265 * channel_density_km_per_km2"
  - "IF slope_std_deg IS high THEN 0.0722319 + 0.341321 * slope_std_deg - 0.395712 * relief_log - 0.138295 * ridge_prominence_m + 0.722145 * crater_area_share + 0.234082 * channel_density_km_per_km2"
  - "IF ridge_prominence_m IS low AND relief_log IS low THEN -0.714749 - 0.409046 * slope_std_deg + 0.743263 * relief_log + 0.519425 * ridge_prominence_m + 0.909786 * crater_area_share - 0.196548 * channel_density_km_per_km2"
  - "IF ridge_prominence_m IS medium THEN 0.850652 - 0.181869 * slope_std_deg + 0.247441 * relief_log + 0.115519 * ridge_prominence_m - 0.298388 * crater_area_share - 0.387675 * channel_density_km_per_km2"
  - "IF ridge_prominence_m IS high THEN 0.56573 - 0.246157 * slope_std_deg + 0.513617 * relief_log + 0.135209 * ridge_prominence_m - 0.296302 * crater_area_share - 0.404515 * channel_density_km_per_km2"
  - "IF crater_area_share IS high AND relief_log IS medium THEN 1.35795 - 0.232309 * slope_std_deg + 0.380668 * relief_log + 0.067008 * ridge_prominence_m - 0.833647 * crater_area_share + 0.309582 * channel_density_km_per_km2"
  - "IF channel_density_km_per_km2 IS high AND relief_log IS medium THEN -0.522391 + 0.0367471 * slope_std_deg + 0.430717 * relief_log + 0.0216507 * ridge_prominence_m + 0.113435 * crater_area_share - 0.149809 * channel_density_km_per_km2"
