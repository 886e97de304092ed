# Issue 17's fix floor on a survey long enough to have "a USBL fix a minute": ten minutes of lawnmower
# at 1.5 m/s (about 900 m) with the Oculus M1200d, a GNSS fix at the surface before the dive and a USBL
# fix every 60 s from a ship keeping station over the middle of the box. The floor: the final error
# <= 0.5 % of the distance with the realistic biases on, worst of 20 seeds. Differs from survey.yaml
# (where the navigation was first checked) in sonar, speed, depth, leg length and floor slope; the
# survey-usbl.yaml pass is 100 s with a single USBL fix, where 0.5 % of the distance (0.5 m) is the
# fix's own σ. Pings at 2 Hz keep the images cheap: the floor is about navigation.
name: survey-usbl-long
description: "Ten-minute survey at 1.5 m/s, Oculus M1200d, GNSS before the dive, a USBL fix a minute"
seed: 7
sonar: {profile: oculus-m1200d, tilt_deg: 20, range_min_m: 0.5, range_max_m: 20.0}
frame_rate_hz: 2
frames: 1200
trajectory:
  speed_mps: 1.5
  altitude_m: 5.0
  yaw_rate_deg_s: 10.0
  waypoints: [[0.0, 0.0], [150.0, 0.0], [150.0, 30.0], [0.0, 30.0], [0.0, 60.0], [150.0, 60.0],
              [150.0, 90.0], [0.0, 90.0], [0.0, 120.0], [150.0, 120.0]]
seafloor: {depth_m: 40.0, slope: [-0.01, 0.02], material: sand}
objects:
  - {id: box-a, shape: box, position: [40.0, 1.0], size: [1.0, 0.6, 0.4], yaw_deg: 20}
  - {id: rock-b, shape: sphere, position: [110.0, 59.0], radius_m: 0.6, height_m: 0.5}
  - {id: wreck-c, shape: wreck, position: [75.0, 121.0], length_m: 8.0, beam_m: 2.5, height_m: 1.8,
     deckhouse_height_m: 0.6, yaw_deg: 5}
navigation:
  dvl:
    dropout_windows_s: [[200.0, 230.0]]
  usbl: {interval_s: 60.0, transceiver_ne_m: [75.0, 60.0], transceiver_depth_m: 3.0}
