"""ROS 2 nodes of the advisory stack. They translate between messages and core calls only."""
