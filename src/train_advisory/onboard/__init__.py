"""What runs on the train, without ROS: replanning, advice, and the replanner's session."""
