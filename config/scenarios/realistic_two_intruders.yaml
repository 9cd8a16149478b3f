name: two_intruders
description: >
  Two intruders: one head-on at 5 m/s, one crossing from the right at 5 m/s; both
  reach the ego's path about 7 s from now, so no single turn clears both.
vehicle_file: ../vehicles/small_quad.yaml
# Attitude level: (dT [N] from hover thrust m g, phi_c [rad], theta_c [rad]). The centre is an
# offset from the trim that holds the current velocity against drag (11.5 deg of pitch at 5 m/s),
# so these semi-axes are the authority left for avoidance: 12 deg of roll and pitch either way
# (trim plus bound stays inside the vehicle's 35 deg), 3 N of thrust (0.3 g).
control_bound:
  center: [0.0, 0.0, 0.0]
  semi_axes: [3.0, 0.2094, 0.2094]
ego:
  position: [-35.0, 0.0, 20.0]
  velocity: [5.0, 0.0, 0.0]
  heading_deg: 0.0
  # One-sigma errors of an onboard EKF with GNSS: 0.3 m, 0.1 m/s, 1 deg of attitude.
  sigma: {position: 0.3, velocity: 0.1, attitude: 0.0175, rate: 0.02}
  goal: [40.0, 0.0, 20.0]
  cruise_speed: 5.0        # m/s the downstream MPC flies toward the goal
intruders:
  - id: intruder_1
    position: [35.0, 1.0, 20.0]
    velocity: [-5.0, 0.0, 0.0]
    # A cooperative track (ADS-B/FLARM-class broadcast or a good onboard tracker): 0.5 m, 0.2 m/s.
    sigma: {position: 0.5, velocity: 0.2}
    model: constant_velocity
    accel_sigma: 0.3         # m/s^2: a drone on its course with gusts and small corrections
  - id: intruder_2
    position: [2.0, -35.0, 20.0]
    velocity: [0.0, 5.0, 0.0]
    # A cooperative track (ADS-B/FLARM-class broadcast or a good onboard tracker): 0.5 m, 0.2 m/s.
    sigma: {position: 0.5, velocity: 0.2}
    model: constant_velocity
    accel_sigma: 0.3         # m/s^2: a drone on its course with gusts and small corrections
# 5 m: about ten rotor spans; the wake and the tracks' tails are inside it.
separation: 5.0
# 5 s of look-ahead is 50 m of closing at 10 m/s; 0.2 s steps (N = 25) keep the rows 0.1 s apart.
dt: 0.2
horizon: 5.0
confidence: 0.997
weights:
  mu: {start: 1.0, end: 1.0}
  smoothness: 0.1
# The progress objective (docs/math.md section 17): the sets kept near the path to the goal, one
# metre of RMS detour worth 0.3 of mean set size; `objective: size` is the paper's.
design: {containment: soc, directions: refine, refine_iterations: 5, nodes: 8, objective: progress,
         progress_weight: 0.3}
simulation: {duration: 25.0, rate: 10.0, position_noise: 0.1, velocity_noise: 0.05, seed: 0}
# The linear model must hold: measured under the full bound at hover, 5 and 8 m/s; up to 1 m it
# is added to the separation.
validity: {tolerance: 1.0, speeds: [0.0, 5.0, 8.0], samples: 16}
