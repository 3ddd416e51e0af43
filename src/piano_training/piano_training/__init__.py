"""The training library of the piano mover, without ROS: run options, in-process trainer and its fused
compiled loops, the tables format, experiments on Ray, the OMPL yardstick and pictures."""
