# rotorpy's AscTec Hummingbird (rotorpy.vehicles.hummingbird_params), written as a user would
# write a vehicle file from a simulator's data, for flights on `plant: rotorpy`: the avoider
# designs with this file's linear model, the truth flies rotorpy's physics (rotor drag, induced
# inflow, translational lift, parasitic drag, motor dynamics, its own attitude PD).
# Units: kg, kg m^2, m/s^2, 1/s, N, N m, s.
name: rotorpy_hummingbird
mass: 0.5                          # mass
inertia: [3.65e-3, 3.68e-3, 7.03e-3]   # Ixx, Iyy, Izz
g: 9.81                            # rotorpy's gravity
input_level: attitude              # flown with rotorpy's cmd_ctatt (collective thrust, attitude)
# Linear drag from rotorpy's terms at the hover rotor speed omega_h = sqrt(m g / (4 k_eta)) =
# 469 rad/s: rotor drag 4 k_d omega_h / m = 4 x 1.19e-4 x 469 / 0.5 = 0.45 1/s in the rotor plane,
# plus the parasitic c_D |v| v / m linearised at 5 m/s (0.5e-2 x 5 / 0.5 = 0.05); vertically the
# induced inflow 4 k_z omega_h / m = 0.87 plus 1e-2 x 5 / 0.5 = 0.1.
drag: [0.5, 0.5, 0.97]
# rotorpy's attitude loop is a PD on the attitude error (kp_att 544, kd_att 46.64), so per axis
# phi'' = 544 (phi_c - phi) - 46.64 phi': omega_n = sqrt(544) = 23.32 rad/s, zeta = 46.64 /
# (2 omega_n) = 1.0; the first-order tau is the time its critically damped step response takes
# to reach 1 - 1/e of the way (about 2.15 / omega_n).
inner_loop:
  order: 1
  tau: [0.092, 0.092]
  gain: [1.0, 1.0]
  omega_n: [23.32, 23.32]
  zeta: [1.0, 1.0]
  accel_tau: [0.092, 0.092, 0.01]
# The package's own flight controller (its model-error flights use it) set to rotorpy's loop:
# attitude_p rate_p = omega_n^2 = 544 and rate_p = 2 zeta omega_n = 46.64.
flight_controller:
  attitude_p: [11.66, 11.66, 4.0]
  rate_p: [46.64, 46.64, 10.0]
  max_torque: [1.0, 1.0, 0.1]        # N m: about 2 x 12.5 N x 0.12 m of differential thrust, kept small
  max_thrust: 50.1                   # N: 4 k_eta omega_max^2 = 4 x 5.57e-6 x 1500^2
  min_thrust: 0.1                    # N (rotorpy: 0; the package needs > 0)
  thrust_tau: 0.005                  # s: rotorpy's motor time constant tau_m
  max_tilt_deg: 45.0                 # rotorpy limits no tilt; the package checks its bound against this
