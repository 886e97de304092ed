"""The ROS 2 bridge service: flsight topics as ROS 2 CDR on Zenoh, ROS 2 drivers onto the bus."""
