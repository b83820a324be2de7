"""Offline tools without ROS: the one-process closed loop and the learners that equal the fleet,
oracle predictors, the exponential model's identification and the replay exporter."""
