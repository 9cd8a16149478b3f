name: crossing_streams
description: >
  Two streams of three small quadrotors, 15 m apart in line, cross at right angles at 4 m/s:
  the streams meet at the crossing point and fly on, in line, to 30 m beyond it. Each flies
  acceleration setpoints and runs its own avoider.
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
simulation: {duration: 45.0, rate: 10.0, position_noise: 0.1, velocity_noise: 0.05, seed: 0}
validity: {tolerance: 1.0, speeds: [0.0, 4.0], samples: 8}
fleet:
  streams: {center: [0.0, 0.0, 20.0], per_stream: 3, spacing: 15.0, length: 60.0, angle_deg: 90.0}
  cruise_speed: 4.0
  sigma: {position: 0.1, velocity: 0.05, attitude: 0.01, rate: 0.01}
  goal_tolerance: 1.5
  cooperation: {enabled: true, allowance: 0.5, link_timeout: 1.0}
link: {rate: 10.0, latency: 0.1, loss: 0.0, position_noise: 0.1, velocity_noise: 0.05, accel_sigma: 2.0}
