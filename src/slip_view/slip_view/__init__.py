"""The fleet in the Foxglove app: the viewer node, the channels it serves, the scene it draws from the
learned slip map and the ring's state (pure modules), and the shipped Foxglove layout."""
