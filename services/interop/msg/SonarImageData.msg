# marine_acoustic_msgs/msg/SonarImageData -- the interface definition, as published in
# apl-ocean-engineering/marine_msgs (branch ros2, release 2.1.0, commit 14bddb4),
# marine_acoustic_msgs/msg/SonarImageData.msg, BSD-3-Clause (Copyright the marine_msgs authors).
# Kept as its text: services/interop/ros2.py registers it in rosbags' typestore, whose definition
# the rosbag2 file then carries. Do not edit: a different definition is a different type on the wire.
#
bool    is_bigendian

uint32  DTYPE_UINT8 = 0
uint32  DTYPE_INT8 = 1
uint32  DTYPE_UINT16 = 2
uint32  DTYPE_INT16 = 3
uint32  DTYPE_UINT32 = 4
uint32  DTYPE_INT32 = 5
uint32  DTYPE_UINT64 = 6
uint32  DTYPE_INT64 = 7
uint32  DTYPE_FLOAT32 = 8
uint32  DTYPE_FLOAT64 = 9

uint32  dtype

# the number of beams associated with the image
uint32 beam_count

# The actually pixel data in row-major (beam_index major) format
uint8[] data
