# Static constraints for the avoider node (parameter `static_file`), world frame ENU, metres.
# The same mapping as a scenario's `static` key (docs/scenarios.md, "Static constraints"):
#   ros2 run reach_ca avoider --ros-args -p static_file:=config/static/example.yaml
# Every face and obstacle becomes rows of every design and is part of every tube check.
geofence:
  box: {min: [-50.0, -20.0, -10.0], max: [50.0, 20.0, 10.0]}
altitude: {floor: -5.0, ceiling: 5.0}
obstacles:
  - {id: mast, box: {center: [30.0, -8.0, 0.0], half_size: [0.5, 0.5, 10.0], yaw_deg: 0.0}}
  - {id: tree, ellipsoid: {center: [-30.0, 10.0, 0.0], semi_axes: [1.5, 1.5, 3.0]}}
clearance: 0.5
