name: infeasible
description: >
  An encounter with no safe answer, to show how one is reported. The intruder at (1, 0.5, 0) m
  flies -x at 0.2 m/s straight at the ego (at (-1, 0.5, 0) m, +x at 0.2 m/s): the centres meet at
  t = 5 s. The ego's torque bound is twenty times smaller than in head_on, so even its whole control
  bound moves it about 0.33 m by t = 5 s, far short of the 1 m separation. Expected: status
  unsafe, a planned shortfall of about 1.1 m, exit code 1.
vehicle_file: ../vehicle.yaml
# Why there is no answer. Through the four integrators from torque to position a constant torque
# tau moves the vehicle by g tau T^4 / (24 J): with tau = 3e-6 N m, J = 2.3e-3 kg m^2 and T = 5 s
# that is 0.33 m (and a thrust change of 0.01 N moves it 0.125 m vertically). On a collision
# course the ego needs 1 m plus both sets' radii. The program then uses its slack (exact penalty,
# docs/math.md section 6) and reports the shortfall; the verifier reports the worst margin (about
# -1.1 m at t = 5 s); the design is never reported as safe. (With head_on's bound of 6e-5 N m
# this same collision course is safe, +5 mm: the small bound is what makes it infeasible.)
control_bound:
  center: [0.0, 0.0, 0.0]
  semi_axes: [0.01, 3.0e-6, 3.0e-6]
ego:
  position: [-1.0, 0.5, 0.0]
  velocity: [0.2, 0.0, 0.0]
  # One-sigma estimate errors; the initial set is their 99.7 percent ellipsoid (as head_on).
  sigma: {position: 0.02, velocity: 0.005, attitude: 1.0e-4, rate: 2.0e-5}
  goal: [3.0, 0.5, 0.0]
intruders:
  - id: intruder_1
    position: [1.0, 0.5, 0.0]
    velocity: [-0.2, 0.0, 0.0]   # straight at the ego: the centres meet at t = 5 s
    sigma: {position: 0.02, velocity: 0.005}
    model: constant_velocity
    accel_sigma: 0.01        # m/s^2: a cruising drone holding its course (0.125 m over 5 s)
separation: 1.0
dt: 0.25
horizon: 5.0
confidence: 0.997
weights:
  mu: {start: 1.0, end: 1.0}
  smoothness: 0.1
design: {containment: soc, directions: refine, refine_iterations: 5, nodes: 8}
simulation: {duration: 12.0, rate: 10.0, position_noise: 0.01, velocity_noise: 0.005, seed: 0}
