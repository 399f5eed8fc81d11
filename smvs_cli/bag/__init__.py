"""ROS 2 bags (MCAP): the writer thread, the topic schema, readers, recovery."""
