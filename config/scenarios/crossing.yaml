name: crossing
description: >
  A crossing encounter at 90 degrees. The ego at (-1, 0, 0) m flies +x at 0.2 m/s; the intruder
  at (0, -2.5, 0) m flies +y at 0.5 m/s. Both nominal paths reach the origin at t = 5 s: they
  meet, a collision at the end of the horizon (the paper's collision time T), unless designed.
vehicle_file: ../vehicle.yaml
# Why these numbers. The ego can only move its position set by g tau t^4 / (24 J) by time t (four
# integrators from torque to position): 1/16 of its 6.7 m authority at t = 2.5 s, so it cannot
# dodge early. A crosser closing at relative speed v_rel is inside the 1 m separation for
# 2 / v_rel seconds around the meeting, i.e. from t = 5 - 1 / v_rel. Measured with this file
# (torque bound 6e-5 N m): a crosser at 0.2 m/s (in conflict from t = 1.5 s) leaves the program a
# 0.22 m shortfall (unsafe); 0.3 m/s is the slowest that is safe (+4.5 mm); 0.5 m/s (in conflict
# from t = 3.1 s) is used here, safe with the 5 mm buffer. The
# ego's start is moved from the paper's (-1, 0.5, 0) to (-1, 0, 0) so the paths meet exactly.
# Ubar = E(center, diag(semi_axes^2)) over (dF [N, from hover thrust m g], tau_x [N m], tau_y [N m]),
# as head_on.yaml: 6e-5 N m is about 6.7 m of lateral authority over 5 s, and held at Ubar the
# ego's tube swallows the intruder's (margin before design about -3.9 m).
control_bound:
  center: [0.0, 0.0, 0.0]
  semi_axes: [0.1, 6.0e-5, 6.0e-5]
ego:
  position: [-1.0, 0.0, 0.0]
  velocity: [0.2, 0.0, 0.0]
  # One-sigma estimate errors; the initial set is their 99.7 percent ellipsoid (as head_on).
  sigma: {position: 0.02, velocity: 0.005, attitude: 1.0e-4, rate: 2.0e-5}
  goal: [3.0, 0.0, 0.0]
intruders:
  - id: crosser
    position: [0.0, -2.5, 0.0]
    velocity: [0.0, 0.5, 0.0]   # 90 degrees to the ego's course, at the origin at t = 5 s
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
