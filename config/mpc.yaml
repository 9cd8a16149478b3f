# Parameters of the `mpc` node (reach_ca/interface/params.py). These are the code's defaults.
#   ros2 run reach_ca mpc --ros-args --params-file config/mpc.yaml
# With `scenario` set, vehicle, control_bound and dt come from that file (delete them here or keep
# them equal), and the goal is the scenario's ego.goal unless `goal` is given.
mpc:
  ros__parameters:
    scenario: ''
    world_frame: map
    body_frame: base_link           # ego odometry child_frame_id; frame_id of cmd
    vehicle_file: ''                # vehicle YAML (input level, drag, inner loop); '' = vehicle.* at the torque level
    vehicle:
      mass: 0.5
      inertia: [0.0023, 0.0023, 0.004]
      g: 9.81
    control_bound:
      center: [0.0, 0.0, 0.0]
      semi_axes: [0.1, 6.0e-05, 6.0e-05]
    dt: 0.25                        # s; a tube with another dt rebuilds the MPC
    max_future: 0.1
    max_sigma_pos: 5.0
    max_sigma_vel: 5.0
    max_sigma_angle: 1.0
    max_sigma_rate: 10.0
    quat_tolerance: 0.01
    # goal: [0.0, 0.0, 0.0]         # m, world; default: the scenario's ego.goal, else the origin
    rate: 20.0                      # Hz; each command is held to the next (1/rate s, or to the tube's next step boundary)
    horizon: 8                      # steps of dt
    position_weight: 1.0
    velocity_weight: 4.0
    tilt_weight: 10.0
    rate_weight: 1.0
    effort_weight: 1.0
    require_tube: true              # false: fly inside the plain bound Ubar (no avoidance)
    odom_timeout: 0.5               # s: no odometry for this long -> hover
    use_timer: true
    command_on_tube: true           # command at once when a new tube arrives
    cruise_speed: 0.0               # m/s toward the goal; 0 = regulate straight to it
    estimate_wind: true             # predict with its own estimate of the steady disturbance (odom, the commands sent)
