# marine_acoustic_msgs/msg/PingInfo -- the interface definition, as published in
# apl-ocean-engineering/marine_msgs (branch ros2, release 2.1.0, commit 14bddb4),
# marine_acoustic_msgs/msg/PingInfo.msg, BSD-3-Clause (Copyright the marine_msgs authors).
# Kept as its text: services/interop/ros2.py registers it in rosbags' typestore, whose definition
# the rosbag2 file then carries. Do not edit: a different definition is a different type on the wire.
#
# Center frequency of sonar in Hz
# Set to 0 if unavailable
float32 frequency

# Speed of sound (m/s) used to calculate ranges;
# Set to 0 if unavailable
float32 sound_speed

# Sonar reported -3db beamwidths
# May be empty if not reported
# reported in radians
float32[] tx_beamwidths
float32[] rx_beamwidths
