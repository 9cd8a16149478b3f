# Parameters of the `avoider` node (reach_ca/interface/params.py declares them, with ranges and
# descriptions: `ros2 param describe /avoider <name>`). These are the code's defaults.
#   ros2 run reach_ca avoider --ros-args --params-file config/avoider.yaml
# With `scenario` set, the vehicle, control_bound and design values (dt ... mu_end) come from that
# file: delete them here, or keep them equal to the file's (a value that disagrees is refused).
avoider:
  ros__parameters:
    scenario: ''                    # scenario YAML; '' = the explicit parameters below
    world_frame: map                # odometry header.frame_id (world, ENU)
    body_frame: base_link           # ego odometry child_frame_id; frame of control_set
    vehicle_file: ''                # vehicle YAML (input level, drag, inner loop); '' = vehicle.* at the torque level
    vehicle:
      mass: 0.5                     # kg
      inertia: [0.0023, 0.0023, 0.004]   # kg m^2, body frame (diagonal, or 9 numbers row-major)
      g: 9.81                       # m/s^2
    control_bound:                  # Ubar = E(center, diag(semi_axes^2)) over (dF N, tau_x N m, tau_y N m)
      center: [0.0, 0.0, 0.0]
      semi_axes: [0.1, 6.0e-05, 6.0e-05]
    # Design (read-only: the programs are built at start)
    dt: 0.25                        # s, step of the tube
    steps: 20                       # N: horizon N dt = 5 s
    separation: 1.0                 # m, between the position sets
    buffer: 0.005                   # m, added inside the program only
    confidence: 0.997               # mass of the ego's and every track's initial set
    containment: soc                # soc | lmi
    directions: refine              # fixed | refine
    refine_iterations: 5
    smoothness: 0.1
    mu_start: 1.0                   # size weights mu_k, linear from mu_start to mu_end
    mu_end: 1.0
    max_intruders: 8                # most tracks per design (the nearest)
    # Input validation (changeable at run time)
    max_future: 0.1                 # s a stamp may be ahead of this node's clock
    max_sigma_pos: 5.0              # m, largest position sigma accepted
    max_sigma_vel: 5.0              # m/s, largest velocity sigma accepted
    max_sigma_angle: 1.0            # rad, largest roll/pitch sigma accepted (ego)
    max_sigma_rate: 10.0            # rad/s, largest roll/pitch-rate sigma accepted (ego)
    quat_tolerance: 0.01            # | |q| - 1 | beyond which a message is rejected
    # Time and fallbacks (changeable at run time)
    track_timeout: 1.0              # s: a track older than this is dropped
    odom_timeout: 0.5               # s: no ego odometry for this long -> fallback (ERROR)
    deadline: 0.2                   # s of wall time per design; beyond -> previous tube (WARN)
    max_track_range: 150.0           # m: farther tracks are not designed against
    verify_samples: 2               # verifier samples per step in the tube check
    min_previous_steps: 4           # a previous tube is reused while this many steps are left
    warm_refine_iterations: 0       # refinements when starting from the previous design (alternation across updates)
    track_model: constant_velocity  # constant_velocity | quadrotor
    track_accel_sigma: 0.05         # m/s^2, constant_velocity tracks
    track_beta: 1.0                 # quadrotor tracks: control set beta^2 Mbar
    plan_period: 0.25               # s: watchdog plan when no odometry came (read-only)
    markers: true                   # publish ~/tubes when subscribed
    marker_samples: 48              # points per outline
    model_error_tolerance: 0.5      # m: the start-up model error up to this is added to the separation; beyond, exit 2
    model_error_speeds: [0.0]       # m/s along the heading, where the start-up measurement flies
    trim_resolution: 1.0            # m/s: the attitude level's trim follows the speed in these steps
    managed: false                  # true: a lifecycle node waiting for configure/activate (read-only)
    expected_publishers:            # publishers each input topic should have; else WARN; -1 = not checked
      odom: 1
      intruders: 1
    cooperate: true                 # with scenario FLEET_FILE#VEHICLE_ID: exchange committed tubes (docs/fleet.md)
    static_file: ''                 # static constraints YAML (geofence, altitude, obstacles); '' = the scenario's (read-only)
    alerts:                         # graded alerts per track on /diagnostics (changeable at run time)
      corrective_fraction: 0.5      # mean alpha_k below this: corrective instead of preventive
      hysteresis: 1.0               # s the computed level must stay lower before the shown one drops
      persistence: 0.0              # s a higher computed level must last before it is shown
    estimate_wind: true             # the in-flight disturbance estimate centres the tubes' W and sets the trim (airspeed)
    wind:                           # its Kalman filter (read-only; docs/math.md section 16)
      disturbance_noise: 0.05       # (m/s^2)/sqrt(s): the disturbance's random walk
      velocity_noise: 0.1           # (m/s^2)/sqrt(s): white acceleration noise on v'
      prior_sigma: [0.5, 0.5, 0.5]  # m/s^2: before any update; widens W until converged
      quantile: 0.99                # mass of the estimate's chi-square ellipsoid that widens W
      min_updates: 10               # converged after this many updates ...
      converged_sigma: 0.15         # ... and every sigma of the disturbance at most this (m/s^2)
