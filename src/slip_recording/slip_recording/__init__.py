"""Recording and playback: the recorder node, the rosbag2 (MCAP) writer, recovery of an unfinished
bag, the bag reader and play."""
