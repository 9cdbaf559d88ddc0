# Richness: a Takagi–Sugeno system on the coarse DEM features
# (ilp.onboard.science.features.coarse_features)
# calibrated against the truth science score (ilp.sim.science.truth_science;
# docs/science-truth.md).
# Made 2026-12-13 13:33 UTC by:
#   python -m ilp.sim.calibrate --extractor coarse --train mars-default-s1 mars-cratered-plain-s1 mars-smooth-plain-s1 mars-default-s2 mars-cratered-plain-s2 mars-smooth-plain-s2 --test mars-default-s3 mars-cratered-plain-s3 mars-smooth-plain-s3 mars-default-s4 mars-cratered-plain-s4 mars-smooth-plain-s4 --out richness-coarse.yaml
# starting from the hand rule base ilp/data/science/richness-coarse-rules.yaml (consequents, then memberships)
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
# Spearman rho on the held-out frames: fitted 0.894, hand rule base 0.833;
#   per held-out flight (fitted): mars-default-s3 0.574, mars-cratered-plain-s3 0.950, mars-smooth-plain-s3 0.532, mars-default-s4 0.261, mars-cratered-plain-s4 0.855, mars-smooth-plain-s4 0.520.
# Training: rho fitted 0.947, hand 0.832; RMS residual 0.0284.
# The output is clipped to [0, 1] by its user (first-order consequents can overshoot).
tnorm: min
default: 0.0
inputs:
  relief_m:
    low: [trapezoid, 0.627386, 0.750326, 13.6295, 36.7072]
    medium: [triangle, 15.1144, 53.0806, 144.22]
    high: [trapezoid, 62.5856, 157.169, 9986.34, 9996.96]
  slope_mean_deg:
    low: [trapezoid, 0.320514, 0.512641, 2.34177, 4.95668]
    medium: [triangle, -0.209927, 6.03113, 9.73237]
    high: [trapezoid, 9.12763, 12.9792, 106.116, 111.621]
  slope_p90_deg:
    low: [trapezoid, 0.489395, 0.523515, 3.96643, 6.3817]
    medium: [triangle, 1.44617, 6.55534, 17.2256]
    high: [trapezoid, 6.25327, 12.6307, 22.3817, 101.361]
rules:
  - "IF relief_m IS low AND slope_p90_deg IS low THEN 0.017078 + 0.00630034 * relief_m + 0.455636 * slope_mean_deg - 0.125322 * slope_p90_deg"
  - "IF relief_m IS low AND slope_p90_deg IS medium THEN -2.47314 + 0.0343472 * relief_m + 1.10207 * slope_mean_deg - 0.260318 * slope_p90_deg"
  - "IF relief_m IS medium AND slope_p90_deg IS low THEN 3.43952 + 0.0675543 * relief_m + 2.58501 * slope_mean_deg - 2.55543 * slope_p90_deg"
  - "IF relief_m IS medium AND slope_p90_deg IS medium THEN 0.673444 + 0.00279258 * relief_m - 0.105417 * slope_mean_deg + 0.0323321 * slope_p90_deg"
  - "IF relief_m IS high AND slope_p90_deg IS medium THEN 0.829246 + 0.00136915 * relief_m - 0.260399 * slope_mean_deg + 0.0994523 * slope_p90_deg"
  - "IF relief_m IS high AND slope_p90_deg IS low THEN 0.0"
  - "IF slope_p90_deg IS medium AND slope_mean_deg IS low THEN 0.237483 - 0.0334218 * relief_m - 1.21869 * slope_mean_deg + 0.74448 * slope_p90_deg"
  - "IF slope_p90_deg IS high AND slope_mean_deg IS low THEN 11.2265 + 0.040402 * relief_m - 1.56108 * slope_mean_deg - 0.522978 * slope_p90_deg"
  - "IF slope_p90_deg IS high AND slope_mean_deg IS medium THEN 0.695694 + 0.000486068 * relief_m + 0.0596479 * slope_mean_deg - 0.0183347 * slope_p90_deg"
  - "IF slope_p90_deg IS high AND slope_mean_deg IS high THEN 0.725004 + 0.000337107 * relief_m - 0.0525517 * slope_mean_deg + 0.0268219 * slope_p90_deg"
