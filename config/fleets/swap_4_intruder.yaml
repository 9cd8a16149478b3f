name: swap_4_intruder
description: >
  The four-drone swap with a non-cooperative drone crossing the circle at 5 m/s: it shares
  nothing (no commitment, no link), the cooperating vehicles track it with their own sensors
  and predict it at constant velocity.
vehicle_file: ../vehicles/small_quad_calm.yaml
input_level: acceleration
# World-frame acceleration setpoints (m/s^2): 1.2 m/s^2 of authority horizontally and 0.8 vertically
# about the centre, which the fleet moves to the cruise input toward the goal (drag x cruise
# velocity) and to hover near it.
control_bound:
  center: [0.0, 0.0, 0.0]
  semi_axes: [1.2, 1.2, 0.8]
separation: 3.0
dt: 0.2
horizon: 4.0
confidence: 0.997
weights:
  mu: {start: 1.0, end: 1.0}
  smoothness: 0.1
design: {containment: soc, directions: refine, refine_iterations: 3, nodes: 6}
simulation: {duration: 25.0, rate: 10.0, position_noise: 0.1, velocity_noise: 0.05, seed: 0}
validity: {tolerance: 1.0, speeds: [0.0, 4.0], samples: 8}
fleet:
  circle: {center: [0.0, 0.0, 20.0], radius: 25.0, count: 4, phase_deg: 0.0}
  cruise_speed: 4.0
  sigma: {position: 0.1, velocity: 0.05, attitude: 0.01, rate: 0.01}
  goal_tolerance: 1.5
  cooperation: {enabled: true, allowance: 0.5, link_timeout: 1.0}
link: {rate: 10.0, latency: 0.1, loss: 0.0, position_noise: 0.1, velocity_noise: 0.05, accel_sigma: 2.0}
intruders:
  - id: intruder_1
    position: [-30.0, -30.0, 20.0]
    velocity: [3.5, 3.5, 0.0]
    sigma: {position: 0.3, velocity: 0.1}
    model: constant_velocity
    accel_sigma: 0.3
