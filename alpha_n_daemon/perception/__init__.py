"""From detections to the binary "path blocked" result the path planner uses."""
