# The world of tests/integration/test_height_sigma_world.py (issue 15 item 7): an ARIS 3000 (no shipped
# world's sonar) at 1.6 m over a 3 % slope, crates of 0.25-0.45 m; the imaging ideal, but the mount's
# tilt off by a uniform ±0.87° (σ 0.50°, the mapper's declared tilt_sigma_deg) and the MRU's roll and
# pitch biased (σ 0.1°, its declared attitude σ): the errors the mapper's σ claims to cover, no other.
name: calib-aris
description: "ARIS 3000 over crates on a 3 % slope, calibration errors only"
seed: 1
sonar: {profile: aris3000, tilt_deg: 30, range_min_m: 0.7, range_max_m: 5.0}
frame_rate_hz: 15
frames: 300
trajectory:
  speed_mps: 0.6
  altitude_m: 1.6
  waypoints: [[0.0, 0.0], [12.0, 0.0]]
seafloor: {depth_m: 20.0, slope: [0.03, 0.0], material: sand}
objects:
  - {id: crate-25, shape: box, position: [4.0, 0.2], size: [0.5, 0.4, 0.25], yaw_deg: 10}
  - {id: crate-35, shape: box, position: [7.0, -0.3], size: [0.6, 0.4, 0.35], yaw_deg: 0}
  - {id: crate-45, shape: box, position: [10.0, 0.1], size: [0.6, 0.5, 0.45], yaw_deg: 30}
realism:
  preset: ideal
  calibration: {tilt_error_deg: 0.87}
  navigation: {attitude_bias_deg: 0.1}
navigation:
  gnss: {enabled: false}
