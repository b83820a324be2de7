"""The domain model the simulator and the robot side share: vehicle geometry, terrain maps and
friction fields, and slip from measurements (seed eq. 11-16). Pure Python: numpy, no ROS."""
