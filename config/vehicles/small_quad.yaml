# A small quadrotor as a flight stack flies it (about 1 kg, PX4/ArduPilot class), used by the
# realistic scenarios. Units: kg, kg m^2 (body frame, principal axes), m/s^2, 1/s, N, N m, s.
name: small_quad
mass: 1.0
inertia: [0.010, 0.010, 0.018]
g: 9.81
# The avoider designs roll/pitch setpoints and thrust (PX4 VehicleAttitudeSetpoint, MAVROS
# setpoint_raw/attitude); a scenario may ask for another level with its own `input_level` key.
input_level: attitude
# Linear drag v' = ... - D (v - wind), 1/s per world axis. Rotor and body drag of small
# quadrotors is roughly linear in airspeed with D of 0.3 to 0.6 1/s horizontally: at 0.4 the
# vehicle needs 11.5 deg of tilt to hold 5 m/s and 18 deg to hold 8 m/s.
drag: [0.4, 0.4, 0.2]
# The attitude response the linear model uses. These are fits to the simulated flight
# controller below (tests check them against its step response); for a real vehicle put the
# values identified from flight logs (published MPC work on multirotors identifies tau of 0.2
# to 0.26 s and gains of 0.75 to 0.86).
inner_loop:
  order: 1                 # 1: phi' = (k phi_c - phi) / tau; 2: adds the attitude rates
  tau: [0.23, 0.23]        # s, roll and pitch
  gain: [1.0, 1.0]
  omega_n: [9.486833, 9.486833]   # rad/s, second order: sqrt(attitude_p * rate_p)
  zeta: [1.0540926, 1.0540926]    # rate_p / (2 omega_n)
  accel_tau: [0.23, 0.23, 0.03]   # s, the acceleration level's response per world axis
# The acceleration the model does not explain (m/s^2, world axes), carried by every tube with the
# ancillary feedback u = v + K (x - z) (docs/math.md, "Disturbances and ancillary feedback").
# Why this bound: real outdoor flights of small PX4 quadrotors, with this model's gain and drag
# fitted on the same flight, leave an unexplained velocity change of about 0.4 m/s per second
# (standard deviation of 1 s increments, per horizontal axis). The tube lets w sit anywhere in W
# at every instant, so over a window of T s it admits a drift of bound x T, against the logged
# drift's 0.4 sqrt(T) m/s (increments about independent from second to second). The feedback's
# error set settles in about 2 s (closed-loop bandwidth near 1 rad/s), so T = 2 s is the window
# that matters: 0.6 x 2 = 1.2 m/s is 2.1 standard deviations of 0.57 m/s, which covers 96 percent
# of such windows per axis (99.9 percent of 5 s windows); quantile 0.95 states the lower figure.
# Vertical: the thrust loop leaves less (0.4). The bias (the steady part: wind through drag, a
# trim offset) is the in-flight estimator's, zero here. `reach-ca identify` on the vehicle's own
# logs will refine all of it.
disturbance:
  bias: [0.0, 0.0, 0.0]
  bound: [0.6, 0.6, 0.4]
  quantile: 0.95
# The simulated flight controller (cascaded attitude P / rate P at the physics rate) and the
# vehicle's real limits.
flight_controller:
  attitude_p: [4.5, 4.5, 2.0]     # 1/s
  rate_p: [20.0, 20.0, 10.0]      # 1/s
  max_torque: [0.6, 0.6, 0.1]     # N m
  max_thrust: 25.0                # N (thrust to weight 2.5)
  min_thrust: 1.0                 # N
  thrust_tau: 0.03                # s, motor lag
  max_tilt_deg: 35.0
