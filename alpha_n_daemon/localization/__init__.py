"""Where the robot is: wheel odometry between tags, re-calibration at tags."""
