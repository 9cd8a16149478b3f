# small_quad without a disturbance bound: the vehicle the shipped fleets fly. With the bound, W's
# error set (0.64 m) is wider than the fleet's allowance and the feedback's tightening leaves too
# little of the bound for the two-drone swap to keep its 3 m (docs/fleet.md, "Fleet files"); until
# the allowance and the padding are made for W, cooperating fleets fly the model declared exact.
# Everything else is small_quad.yaml's.
# A small quadrotor as a flight stack flies it (about 1 kg, PX4/ArduPilot class), used by the
# realistic scenarios. Units: kg, kg m^2 (body frame, principal axes), m/s^2, 1/s, N, N m, s.
name: small_quad_calm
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
