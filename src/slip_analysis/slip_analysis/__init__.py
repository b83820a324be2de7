"""Analysis of recorded runs (pure: no ROS): run data from a bag, metrics, the seed's figures, the
report, and the comparison of strategies."""
