# PRELIMINARY (s1 -> s2): fitted 0.933
tnorm: min
default: 0.0
inputs:
  slope_std_deg:
    low: [trapezoid, 0.0147802, 0.0295604, 2.04434, 4.03418]
    medium: [triangle, 2.00846, 5.03915, 8.06231]
    high: [trapezoid, 5.02541, 7.99965, 89.9997, 89.9997]
  relief_log:
    low: [trapezoid, -0.00141602, 0.00201991, 1.19964, 1.59914]
    medium: [triangle, 1.17669, 1.7427, 2.19599]
    high: [trapezoid, 1.72976, 2.27154, 4.97154, 4.97154]
  slope_contrast:
    low: [trapezoid, -0.0100153, 0.00836281, 1.77735, 2.42354]
    high: [trapezoid, 1.91348, 2.61475, 100.115, 100.115]
rules:
  - "IF slope_std_deg IS low AND relief_log IS low THEN -0.19734 + 0.149527 * slope_std_deg + 0.0925144 * relief_log - 0.0215985 * slope_contrast"
  - "IF slope_std_deg IS low AND relief_log IS medium THEN -1.82611 + 0.314405 * slope_std_deg - 0.0651131 * relief_log + 0.0745635 * slope_contrast"
  - "IF slope_std_deg IS medium THEN -0.768547 + 0.242377 * slope_std_deg - 0.213099 * relief_log + 0.0984323 * slope_contrast"
  - "IF slope_std_deg IS high THEN -1.12453 + 0.273569 * slope_std_deg + 0.00774091 * relief_log - 0.0496267 * slope_contrast"
  - "IF relief_log IS high AND slope_contrast IS low THEN 0.211915 - 0.325319 * slope_std_deg + 0.565169 * relief_log + 0.789596 * slope_contrast"
  - "IF relief_log IS medium AND slope_contrast IS high THEN 1.6949 - 0.0909537 * slope_std_deg + 0.0132325 * relief_log - 0.06476 * slope_contrast"
  - "IF relief_log IS high AND slope_contrast IS high THEN 2.46698 - 0.201183 * slope_std_deg - 0.0819077 * relief_log + 0.0492041 * slope_contrast"
