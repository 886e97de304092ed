# The survey (survey.yaml, the same world and path) with position aiding: a GNSS fix at the surface
# before the dive (navigation.gnss, on wherever the realism lets fixes speak) and one USBL fix a minute
# from a transceiver on a ship keeping station over the start (navigation.usbl). Issue 17's floor: the
# final error <= 0.5 % of the distance with the realistic biases on (flsight evaluate --scenarios
# survey-usbl). 1000 pings at 10 Hz: 100 s, so one USBL fix at 60 s.
name: survey-usbl
description: "survey.yaml with a GNSS fix before the dive and a USBL fix every 60 s"
seed: 42
sonar: {profile: didson, tilt_deg: 25, range_min_m: 1.0, range_max_m: 11.0}
frame_rate_hz: 10
frames: 1000
trajectory:
  speed_mps: 1.0
  altitude_m: 3.0
  yaw_rate_deg_s: 12.0
  waypoints: [[0.0, 0.0], [30.0, 0.0], [30.0, 10.0], [0.0, 10.0], [0.0, 20.0], [30.0, 20.0]]
seafloor: {depth_m: 15.0, slope: [0.005, 0.01], material: sand}
objects:
  - {id: box-a, shape: box, position: [12.0, 0.5], size: [1.0, 0.6, 0.3], yaw_deg: 20}
  - {id: block-b, shape: cylinder, position: [20.0, -0.6], radius_m: 0.4, height_m: 0.6}
  - {id: mine-1, shape: moored_sphere, position: [16.0, 10.0], radius_m: 0.35, height_m: 1.2}
  - {id: crate-c, shape: box, position: [8.0, 9.4], size: [1.2, 1.2, 1.0], yaw_deg: 45, material: steel}
  - {id: rock-d, shape: sphere, position: [6.0, 20.4], radius_m: 0.5, height_m: 0.45}
  - {id: wreck-e, shape: wreck, position: [14.0, 19.5], length_m: 6.0, beam_m: 2.0, height_m: 1.5,
     deckhouse_height_m: 0.5, yaw_deg: 10}
clutter:
  count: 80
  region: [[-2.0, -3.0], [32.0, 23.0]]
  min_height_m: 0.02
  max_height_m: 0.08
navigation:
  dvl:
    dropout_windows_s: [[45.0, 50.0]]
  usbl: {interval_s: 60.0, transceiver_ne_m: [0.0, 0.0], transceiver_depth_m: 2.0}
