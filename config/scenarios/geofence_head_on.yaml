name: geofence_head_on
description: >
  The paper's head-on encounter (head_on.yaml) beside a geofence wall at y = 2.5 m. Without the
  fence the ego dodges to +y and its designed tube reaches y = 7.2 m (its centre 4.2 m) at 5 s;
  with the fence the program keeps the whole tube inside it: the ego brakes and passes on the
  other side, verified against the intruder and against every face of the fence.
vehicle_file: ../vehicle.yaml
# Ubar = E(center, diag(semi_axes^2)) over (dF [N, from hover thrust m g], tau_x [N m], tau_y [N m]).
# The tube is open loop through a chain of four integrators (torque -> rate -> angle -> velocity
# -> position): a constant torque tau moves the vehicle by g tau T^4 / (24 J) in T seconds,
# 1.1e5 m per N m at T = 5 s for J = 2.3e-3 kg m^2. A torque bound of 6e-5 N m therefore gives
# the ego about 6.7 m of lateral authority over the horizon: enough to clear the intruder with
# room to spare in closed loop (at 3e-5 N m the design is safe but so tight that a 0.3 s track
# delay makes the re-designs infeasible), and a tube that, held at Ubar, swallows the intruder
# (the encounter is meaningful). At 1.2e-4 N m the tilts grow past the linearisation: the
# nonlinear check measured 0.22 m of excursion outside the linear tube, against 0 at 6e-5.
# Thrust: 0.1 N is 2 percent of hover thrust, 1.25 m of vertical authority over 5 s.
control_bound:
  center: [0.0, 0.0, 0.0]
  semi_axes: [0.1, 6.0e-5, 6.0e-5]
ego:
  position: [-1.0, 0.5, 0.0]
  velocity: [0.2, 0.0, 0.0]
  # One-sigma estimate errors; the initial set is their 99.7 percent ellipsoid. Attitude and rate
  # errors are small because the same four-integrator chain multiplies them by g T^2/2 and g T^3/6.
  sigma: {position: 0.02, velocity: 0.005, attitude: 1.0e-4, rate: 2.0e-5}
  goal: [3.0, 0.5, 0.0]
intruders:
  - id: intruder_1
    position: [1.0, 0.0, 0.0]
    velocity: [-0.2, 0.0, 0.0]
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
# The geofence: a box (m, world frame); its +y face at 2.5 m is the wall beside the encounter.
# clearance: the distance the whole position tube keeps from every face.
static:
  geofence: {box: {min: [-20.0, -20.0, -10.0], max: [20.0, 2.5, 10.0]}}
  clearance: 0.0
