"""The ROS message boundary: QoS and message contract, conversion, validation, stamps, parameters."""
