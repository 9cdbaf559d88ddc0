# A cratered plain: Lunae Planum near 12°N 293°E, old (Hesperian) volcanic plains with a
# saturated population of degraded craters and wrinkle ridges but little other relief. The
# balloon floats about 2 km above the ground in the same 10 m/s wind as the default flight.
name: mars-cratered-plain
description: >
  Lunae Planum near 12°N 293°E: old cratered plains with wrinkle ridges; float about 2 km
  above the ground in a 10 m/s wind.
environment: mars
location:
  lat_deg: 12.0
  lon_deg: 293.0
start_time: "2027-03-01T21:21:00Z"   # 09:00 local true solar time at the site
frames: 120
seed: 1
balloon:
  system_mass_kg: 12.0
  float_height_m: 2000.0
  ground_reference_radius_m: 25000.0   # above the regional mean ground
  drag_coefficient: 0.47
  added_mass_coefficient: 0.5
camera:
  width: 1024
  height: 1024
  fov_deg: 70.0
  distortion: [-0.045, 0.012, 0.0002, -0.0001, 0.0]
  overlap: 0.7
  bits: 12
  jitter_deg: 0.2
  jitter_time_s: 5.0
altimeter:
  range_noise_m: 0.1
  dropout_probability: 0.02
  max_range_m: 5000.0
wind:
  model: profile
  speed_mps: 10.0
  toward_deg: 80.0
  turbulence_intensity: 0.1
  turbulence_length_m: 500.0
  vertical_rms_mps: 0.3
terrain:
  source: synthetic
  mean_height_m: 1000.0
  hurst: 0.8
  rms_slope_deg: 1.0          # gentle background relief: the craters carry the structure
  craters:
    law: hartmann2005
    age_gyr: 3.7
    saturation_fraction: 0.1
  channels:
    enabled: false
  ridges:
    density_per_1e4_km2: 6.0
  dunes:
    enabled: false
reference:
  mola:
    pixels_per_degree: 128
    noise_m: 3.0
    track_offset_m: 5.0
  hrsc:
    resolution_m: 50.0
    noise_m: 5.0
processor:
  slowdown: 1.0
