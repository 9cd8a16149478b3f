"""Simulation without ROS: the world and the closed loop on one clock."""
