# Parameters of the `sim` node (reach_ca/interface/params.py). These are the code's defaults.
#   ros2 run reach_ca sim --ros-args --params-file config/sim.yaml -p scenario:=config/scenarios/head_on.yaml
sim:
  ros__parameters:
    scenario: ''                    # scenario YAML; '' = the installed config/scenarios/head_on.yaml
    world_frame: map                # frame_id of the odometry
    body_frame: base_link           # child_frame_id of the ego odometry
    physics_rate: 100.0             # Hz, nonlinear model integration (a multiple of the scenario's rate)
    truth_rate: 20.0                # Hz, truth/ego and truth/intruders
    publish_clock: false            # publish /clock (then run every node with use_sim_time:=true)
    real_time_factor: 1.0           # sim s per wall s (needs publish_clock unless 1.0)
    use_timer: true                 # false: advance only through SimNode.advance() (in-process tests)
    paused: false                   # true holds the world (set it false to start)
    start_time: 1.0                 # s, sim time of the first state (publish_clock / use_sim_time)
    seed: -1                        # noise seed; -1 = the scenario's
    start_subscribers: 0            # with publish_clock: start only once /clock has this many matched subscriptions
    fleet_file: ''                  # a fleet file: fly every vehicle in its namespace, and the link (docs/fleet.md)
