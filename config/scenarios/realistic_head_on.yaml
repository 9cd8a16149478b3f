name: realistic_head_on
description: >
  Two small quadrotors head-on at 5 m/s each (10 m/s closing), 70 m apart, their paths 1 m
  apart laterally: without avoidance they pass inside the 5 m separation about 7 s from now. The
  ego flies attitude setpoints (roll, pitch, thrust) through its flight controller.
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
# 5 m: about ten rotor spans; the wake and the tracks' tails are inside it.
separation: 5.0
# 5 s of look-ahead is 50 m of closing at 10 m/s; 0.2 s steps (N = 25) keep the rows 0.1 s apart.
dt: 0.2
horizon: 5.0
confidence: 0.997
weights:
  mu: {start: 1.0, end: 1.0}
  smoothness: 0.1
# The paper's objective (size) here, as the reference recording replayed by the tests and the demo's
# documented flight were made with it; `objective: progress` (docs/math.md section 17: the sets kept
# near the path to the goal, one metre of RMS detour worth progress_weight of mean set size) is what
# the other realistic encounters fly, and what --objective progress gives the campaign and the bench.
design: {containment: soc, directions: refine, refine_iterations: 5, nodes: 8, objective: size,
         progress_weight: 0.3}
# 30 s: the encounter (about 7 s in) and the way on to the goal 75 m ahead, with time to arrive.
simulation: {duration: 30.0, rate: 10.0, position_noise: 0.1, velocity_noise: 0.05, seed: 0}
# The linear model must hold: measured under the full bound at hover, 5 and 8 m/s; up to 1 m it
# is added to the separation.
validity: {tolerance: 1.0, speeds: [0.0, 5.0, 8.0], samples: 16}
# As a campaign's base (`reach-ca campaign`, the default base): the encounter distribution for
# small drones at real speeds (docs/campaign.md). Every other key of this file stays as it is.
campaign:
  ego_speed: [3.0, 8.0]          # m/s
  speed: [2.0, 10.0]             # m/s, each intruder along its 3-D course
  cpa_time: [5.0, 8.0]           # s: the nominal closest time, at or beyond the first plan's horizon
  vertical_climb: [10.0, 30.0]   # deg, |gamma| of the climbing and descending intruders
  overtaking_speed_difference: 2.0   # m/s
  position_noise: [0.05, 0.3]    # m, one sigma of the ego estimate and of the tracks
  velocity_noise: [0.02, 0.15]   # m/s
  accel_sigma: 0.3               # m/s^2, the prediction bound of every intruder
  altitude: 20.0                 # m, where the ego starts
