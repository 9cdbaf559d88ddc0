# The hand-written coarse richness rule base: the starting point of the calibration
# (python -m ilp.sim.calibrate), readable as a geologist's first glance at a DEM tile.
#
# Inputs are coarse features of the on-board DEM under a frame
# (ilp.onboard.science.features.coarse_features): the relief (2nd to 98th percentile of the
# heights, m) and the mean and 90th percentile of the slope (deg). A high 90th percentile
# over a low mean is steep walls on a gentle background, the signature of craters or
# channels cut into a plain; both high is an upland, steep everywhere. The terms are set from what the words mean on Mars at a frame of
# a few km: "low" relief is a plain (tens of metres at most), "high" an upland or a large
# crater (hundreds of metres); "low" slopes stay below a few degrees, "high" ones reach the
# walls of fresh craters and channels (tens of degrees). The roughness (RMS about the local
# quadratic) is left out: at the on-board DEM's cell it is the stereo noise (a quarter of a
# metre on the smooth plain as on the cratered one).
#
# Every combination of relief and 90th-percentile slope fires some rule. Consequents are
# constants here (what a scientist would say); the calibration makes them
# first order and tunes the memberships.
tnorm: min
default: 0.0
inputs:
  relief_m:
    low: [trapezoid, 0, 0, 15, 40]
    medium: [triangle, 15, 60, 150]
    high: [trapezoid, 60, 150, 10000, 10000]
  slope_mean_deg:
    low: [trapezoid, 0, 0, 2, 4]
    medium: [triangle, 2, 6, 10]
    high: [trapezoid, 6, 10, 90, 90]
  slope_p90_deg:
    low: [trapezoid, 0, 0, 3, 8]
    medium: [triangle, 3, 10, 18]
    high: [trapezoid, 10, 18, 90, 90]
rules:
  # A featureless plain: flat and gentle.
  - IF relief_m IS low AND slope_p90_deg IS low THEN 0.1
  # A plain with small craters or ridges: little relief, but steep walls here and there.
  - IF relief_m IS low AND slope_p90_deg IS medium THEN 0.4
  # Rolling ground.
  - IF relief_m IS medium AND slope_p90_deg IS low THEN 0.3
  - IF relief_m IS medium AND slope_p90_deg IS medium THEN 0.55
  - IF relief_m IS high AND slope_p90_deg IS medium THEN 0.65
  # Broad relief with gentle slopes: a large smooth dome or basin.
  - IF relief_m IS high AND slope_p90_deg IS low THEN 0.45
  # Walls on a gentle background: craters, channels cut into a plain.
  - IF slope_p90_deg IS medium AND slope_mean_deg IS low THEN 0.6
  - IF slope_p90_deg IS high AND slope_mean_deg IS low THEN 0.85
  - IF slope_p90_deg IS high AND slope_mean_deg IS medium THEN 0.85
  # An upland: steep everywhere.
  - IF slope_p90_deg IS high AND slope_mean_deg IS high THEN 0.7
