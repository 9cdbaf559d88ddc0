# PRELIMINARY (s1 -> s2): fitted 0.898
tnorm: min
default: 0.0
inputs:
  relief_m:
    low: [trapezoid, -0.0201093, -0.00966623, 14.6257, 39.019]
    medium: [triangle, 14.8478, 60.123, 150.143]
    high: [trapezoid, 60.025, 150.077, 10000.1, 10000.1]
  slope_mean_deg:
    low: [trapezoid, 0.000203744, 0.000285707, 2.00167, 4.00201]
    medium: [triangle, 2.36144, 6.15712, 10.4605]
    high: [trapezoid, 7.07223, 11.6531, 91.6531, 91.6531]
  slope_p90_deg:
    low: [trapezoid, -0.0480829, -0.0480829, 2.89753, 7.90099]
    medium: [triangle, 3.45358, 10.8257, 18.0905]
    high: [trapezoid, 8.30639, 12.5576, 84.5576, 84.5576]
rules:
  - "IF relief_m IS low AND slope_p90_deg IS low THEN -0.207255 + 0.00183581 * relief_m + 0.00718137 * slope_mean_deg + 0.0931297 * slope_p90_deg"
  - "IF relief_m IS low AND slope_p90_deg IS medium THEN -1.14452 + 0.0059548 * relief_m + 0.616146 * slope_mean_deg - 0.109789 * slope_p90_deg"
  - "IF relief_m IS medium AND slope_p90_deg IS low THEN 0.173149 + 0.030778 * relief_m + 1.75454 * slope_mean_deg - 1.24239 * slope_p90_deg"
  - "IF relief_m IS medium AND slope_p90_deg IS medium THEN 0.599745 + 0.00506065 * relief_m - 0.132252 * slope_mean_deg + 0.0395888 * slope_p90_deg"
  - "IF relief_m IS high AND slope_p90_deg IS medium THEN 0.431792 - 0.00234438 * relief_m - 0.222798 * slope_mean_deg + 0.121866 * slope_p90_deg"
  - "IF relief_m IS high AND slope_p90_deg IS low THEN 0.0"
  - "IF slope_p90_deg IS medium AND slope_mean_deg IS low THEN 0.0967889 + 0.00613929 * relief_m - 0.489403 * slope_mean_deg + 0.215515 * slope_p90_deg"
  - "IF slope_p90_deg IS high AND slope_mean_deg IS low THEN 0.0"
  - "IF slope_p90_deg IS high AND slope_mean_deg IS medium THEN 0.74452 + 0.000636372 * relief_m + 0.112139 * slope_mean_deg - 0.0417752 * slope_p90_deg"
  - "IF slope_p90_deg IS high AND slope_mean_deg IS high THEN 0.577029 + 0.000305401 * relief_m - 0.0345399 * slope_mean_deg + 0.0232908 * slope_p90_deg"
