# A sloped basin of our own (issue 15's floor world): the wave basin's DIDSON and baskets of 0.2-0.5 m,
# on a floor rising 4 % along the track and falling 2 % across it, flown at constant altitude.
name: sloped-basin
description: "DIDSON tilt 45 deg up a 4 % / 2 % slope over four boxes of 0.2-0.5 m"
seed: 5
sonar: {profile: didson, tilt_deg: 45, range_min_m: 1.676, range_max_m: 6.676}
frame_rate_hz: 10
frames: 400
trajectory:
  speed_mps: 0.5
  altitude_m: 3.0
  waypoints: [[0.0, 0.0], [20.0, 0.0]]
seafloor: {depth_m: 6.0, slope: [-0.04, 0.02], material: sand}
vehicle:
  roll_amplitude_deg: 0.5
  pitch_amplitude_deg: 0.5
  yaw_amplitude_deg: 0.2
  heave_amplitude_m: 0.02
objects:
  - {id: box-20, shape: box, position: [5.0, 0.2], size: [0.7, 0.5, 0.2], yaw_deg: 0}
  - {id: box-30, shape: box, position: [9.0, -0.3], size: [0.7, 0.5, 0.3], yaw_deg: 20}
  - {id: box-40, shape: box, position: [13.0, 0.0], size: [0.6, 0.6, 0.4], yaw_deg: 45}
  - {id: box-50, shape: box, position: [17.0, 0.3], size: [0.8, 0.5, 0.5], yaw_deg: 0}
navigation:
  gnss: {enabled: false}
