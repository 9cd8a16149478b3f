"""Test infrastructure shared by the tests, the demo and the benchmarks (needs rclpy): the flight
harnesses (in-process nodes, or the installed executables as processes over DDS), the recorder
and the helpers that start, probe and stop nodes. Not imported by the nodes or the core."""
