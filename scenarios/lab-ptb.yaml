# The laboratory rig of the paper (§2, §7): the ILP gondola under a 1.8 m helium envelope,
# 2.5 m above a mock Martian terrain a few metres across (polystyrene blocks milled from
# MOLA-like relief, here a Mars-like terrain at 1:1000), moved at under 2 cm/s by its
# micro-propulsion units in still indoor air and lit by a fixed lamp.
name: lab-ptb
description: >
  Laboratory planetary test bed: 2.5 m above a 9 m × 6 m mock terrain, a lawnmower survey of
  it flown at 2 cm/s on thrusters closed loop on the navigator's estimate, inside a geofence;
  no wind, Earth gravity and air.
environment: lab
location:
  lat_deg: 32.0
  lon_deg: 20.0
start_time: "2027-03-01T12:00:00Z"
# The survey ends the flight when it reaches its last waypoint; this is only a cap.
frames: 60
seed: 2
balloon:
  system_mass_kg: 2.0
  float_height_m: 2.5
  # Released over the survey's first corner.
  start_xy_m: [-3.0, 1.5]
  drag_coefficient: 0.47
  added_mass_coefficient: 0.5
camera:
  width: 1024
  height: 1024
  fov_deg: 70.0
  overlap: 0.7
  jitter_deg: 0.1
  jitter_time_s: 3.0
altimeter:
  range_noise_m: 0.002
  range_noise_frac: 0.0
  dropout_probability: 0.0
  max_range_m: 10.0
wind:
  model: none
  speed_mps: 0.0
light:
  model: fixed
  elevation_deg: 50.0
  azimuth_deg: 135.0
thrusters:
  enabled: true
  max_thrust_n: 0.05
  velocity_mps: [0.02, 0.0]
# The survey (docs/scenarios.md, route): two 6 m lines along the terrain's length, 1.5 m in
# from its edges (the 3.5 m footprint still reaches them), 3 m apart (side overlap 14 %),
# flown from the corner nearest the release; the geofence is the terrain less 0.5 m.
route:
  survey:
    bounds: terrain
    spacing_m: 3.0
    margin_m: 1.5
  geofence_margin_m: 0.5
  speed_mps: 0.02
terrain:
  source: synthetic
  length_scale: 0.001
  mean_height_m: 0.5
  half_extent_m: [4.5, 3.0]
  floor_height_m: 0.0
  rms_slope_deg: 6.0
  craters:
    age_gyr: 3.8
  channels:
    density_per_1e4_km2: 0.0
  ridges:
    density_per_1e4_km2: 0.0
  dunes:
    density_per_1e4_km2: 0.0
reference:
  mola:
    enabled: false
  hrsc:
    resolution_m: 0.05
    noise_m: 0.005
    margin_m: 1.0
# The rig's ground link: a radio to the control desk, open 20 s in every minute.
comms:
  periodic:
    first_aos: "2027-03-01T12:00:30Z"
    period_s: 60.0
    duration_s: 20.0
    rate_kbps: 256.0
