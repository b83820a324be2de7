"""What every node of the fleet shares: wire formats, stamp rules, and (in the ROS-side modules)
topics, QoS profiles and the lockstep handshake."""
