name: diverging
description: >
  Paper scenario 2 (Fig. 3). As head_on, but the intruder at (1, 0, 0) m also drifts away from the
  ego in y: velocity (-0.2, -0.05, 0) m/s. The centres pass about 0.7 m apart near t = 5 s, still
  inside the 1 m separation, so the encounter must be designed; because the intruder opens the
  gap itself, the designed ego sets can be larger than in head_on.
vehicle_file: ../vehicle.yaml
# Everything except the intruder's velocity is the paper's first scenario (head_on.yaml), so the
# two files differ in one line and the figures compare directly, as the paper's Figs. 2 and 3 do.
# Ubar = E(center, diag(semi_axes^2)) over (dF [N, from hover thrust m g], tau_x [N m], tau_y [N m]).
# A constant torque tau moves the vehicle by g tau T^4 / (24 J) in T seconds through the chain of
# four integrators: 6e-5 N m gives about 6.7 m of lateral authority over 5 s (see head_on.yaml).
# Held at Ubar the ego's tube swallows the intruder's (margin before design about -3.8 m); the
# design is safe with the program's 5 mm buffer.
control_bound:
  center: [0.0, 0.0, 0.0]
  semi_axes: [0.1, 6.0e-5, 6.0e-5]
ego:
  position: [-1.0, 0.5, 0.0]
  velocity: [0.2, 0.0, 0.0]
  # One-sigma estimate errors; the initial set is their 99.7 percent ellipsoid (as head_on).
  sigma: {position: 0.02, velocity: 0.005, attitude: 1.0e-4, rate: 2.0e-5}
  goal: [3.0, 0.5, 0.0]
intruders:
  - id: intruder_1
    position: [1.0, 0.0, 0.0]
    # The paper's second scenario: moving slightly away in y from the ego.
    velocity: [-0.2, -0.05, 0.0]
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
