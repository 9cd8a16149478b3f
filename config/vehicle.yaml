# Default vehicle (docs/math.md section 1): a small quadrotor as used in the planning papers the
# method cites. Units: kg, kg m^2 (body frame, principal axes), m/s^2.
name: small_quadrotor
mass: 0.5
inertia: [2.3e-3, 2.3e-3, 4.0e-3]
g: 9.81
