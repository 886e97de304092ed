# Paper 001 section V-A: the wave basin. DIDSON under a carriage, tilt 45 deg down, window 1.676-6.676 m,
# 0.5 m/s, 368 frames; six plastic baskets 720 x 470 x 330 mm on the bottom. A carriage is rigid, so the
# attitude perturbations are tiny; the measured altitude varied by a few centimetres (paper Fig. 17).
name: wave-basin
description: "Paper 001 V-A: DIDSON tilt 45 deg over six 0.72 x 0.47 x 0.33 m baskets in a wave basin"
seed: 7
sonar: {profile: didson, tilt_deg: 45, range_min_m: 1.676, range_max_m: 6.676}
frame_rate_hz: 10
frames: 368
trajectory:
  speed_mps: 0.5
  altitude_m: 3.18
  waypoints: [[0.0, 0.0], [18.4, 0.0]]
seafloor: {depth_m: 4.0, slope: [0.0, 0.0], material: sand}
vehicle:
  roll_amplitude_deg: 0.1
  pitch_amplitude_deg: 0.1
  yaw_amplitude_deg: 0.05
  heave_amplitude_m: 0.02
objects:
  - {id: basket-1, shape: box, position: [5.0, 0.0], size: [0.72, 0.47, 0.33], yaw_deg: 0}
  - {id: basket-2, shape: box, position: [7.5, 0.3], size: [0.72, 0.47, 0.33], yaw_deg: 0}
  - {id: basket-3, shape: box, position: [10.0, -0.3], size: [0.72, 0.47, 0.33], yaw_deg: 0}
  - {id: basket-4, shape: box, position: [12.5, 0.0], size: [0.72, 0.47, 0.33], yaw_deg: 90}
  - {id: basket-5, shape: box, position: [15.0, 0.4], size: [0.72, 0.47, 0.33], yaw_deg: 0}
  - {id: basket-6, shape: box, position: [17.5, -0.2], size: [0.72, 0.47, 0.33], yaw_deg: 0}
navigation:
  gnss: {enabled: false}  # under a carriage indoors: no surface GNSS fix; the basin's frame is the origin
