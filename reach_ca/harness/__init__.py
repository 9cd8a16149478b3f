"""Flights of the ROS nodes as processes over DDS: start, wait on the graph, record, stop."""
