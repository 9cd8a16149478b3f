name: two_intruders
description: >
  Two intruders at once. The ego at (-1, 0.5, 0) m flies +x at 0.2 m/s (paper scenario 1). The
  head-on intruder at (1, 0, 0) m flies -x at 0.2 m/s (centres 0.5 m apart at t = 5 s); a
  crossing intruder at (0, 3, 0) m flies -y at 0.5 m/s and reaches the ego's nominal position
  (0, 0.5, 0) m at t = 5 s. One program avoids both tubes.
vehicle_file: ../vehicle.yaml
# Why these numbers. The head-on intruder is paper scenario 1 unchanged: alone, it pushes the ego
# to +y. The crosser comes from +y, the side the ego would dodge to, so the two constraints pull
# against each other: measured with this file, both bind (verified margin about +4 to +5 mm
# against each, the 5 mm buffer), which is the case a multi-intruder design must get right. It
# flies at 0.5 m/s for the reason given in crossing.yaml (a slower crosser is in conflict while
# the ego's authority, growing as t^4, is still small). A crosser from -y (flying +y) is also safe
# but then only the head-on intruder binds for most of the horizon. This is also the file where
# the direction refinement (docs/math.md section 7) matters: with the paper's fixed directions from the
# nominal paths (design.directions: fixed) the program cannot meet its fixed rows (17 mm of
# slack) although the verifier, searching its own directions, finds the tubes 0.21 m clear: the
# status is the verifier's (safe), and refined directions meet every row without slack.
# Ubar = E(center, diag(semi_axes^2)) over (dF [N, from hover thrust m g], tau_x [N m], tau_y [N m]),
# as head_on.yaml: about 6.7 m of lateral authority over 5 s; held at Ubar the ego's tube
# swallows both intruders' (margin before design about -3.9 m against each).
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
  - id: head_on
    position: [1.0, 0.0, 0.0]
    velocity: [-0.2, 0.0, 0.0]
    sigma: {position: 0.02, velocity: 0.005}
    model: constant_velocity
    accel_sigma: 0.01        # m/s^2: a cruising drone holding its course (0.125 m over 5 s)
  - id: crosser
    position: [0.0, 3.0, 0.0]
    velocity: [0.0, -0.5, 0.0]  # 90 degrees to the ego's course, at (0, 0.5, 0) m at t = 5 s
    sigma: {position: 0.02, velocity: 0.005}
    model: constant_velocity
    accel_sigma: 0.01
separation: 1.0
dt: 0.25
horizon: 5.0
confidence: 0.997
weights:
  mu: {start: 1.0, end: 1.0}
  smoothness: 0.1
design: {containment: soc, directions: refine, refine_iterations: 5, nodes: 8}
simulation: {duration: 12.0, rate: 10.0, position_noise: 0.01, velocity_noise: 0.005, seed: 0}
