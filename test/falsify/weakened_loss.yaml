name: worst_1
description: 'Falsification evaluation 0 (cma): mitigated margin -0.6628 m, reported
  safe; flown by a WEAKENED avoider ({''separation'': 0.4, ''prediction'': 0.05}:
  a test of the search; the intruders'' accel_sigma here is the weakened one, and
  reach-ca design designs for the full separation) (reach-ca falsify --reproduce worst_1.yaml
  flies it again on the core loop)'
control_bound:
  center:
  - 0.0
  - 0.0
  - 0.0
  semi_axes:
  - 3.0
  - 0.2094
  - 0.2094
ego:
  position:
  - 0.0
  - 0.0
  - 20.0
  velocity:
  - 7.739244698294262
  - 0.0
  - 0.0
  sigma:
    position: 0.12467241011382854
    velocity: 0.03841342850241653
    attitude: 0.0175
    rate: 0.02
  goal:
  - 77.39244698294262
  - 0.0
  - 20.0
  cruise_speed: 7.739244698294262
intruders:
- id: vertical_1
  position:
  - 97.55689058141468
  - 3.4095111642480203
  - 35.40051986449417
  velocity:
  - -4.320557908918669
  - -0.5521175796400147
  - -2.0257886529236013
  sigma:
    position: 0.12467241011382854
    velocity: 0.03841342850241653
  model: constant_velocity
  accel_sigma: 0.015
separation: 5.0
dt: 0.2
horizon: 5.0
confidence: 0.997
weights:
  mu:
    start: 1.0
    end: 1.0
  smoothness: 0.1
design:
  containment: soc
  directions: refine
  refine_iterations: 1
  nodes: 8
simulation:
  duration: 18.0
  rate: 4.0
  position_noise: 0.12467241011382854
  velocity_noise: 0.03841342850241653
  seed: 1565465217
  wind:
  - 4.0238905790938695
  - 0.27043252730281775
  - 0.0
  gusts:
    sigma: 1.2503053841799523
    scale: 116.06190599499531
    seed: 862292294
validity:
  tolerance: 1.0
  speeds:
  - 0.0
  - 5.0
  - 8.0
  samples: 16
vehicle:
  name: small_quad
  mass: 1.0
  inertia:
  - 0.01
  - 0.01
  - 0.018
  g: 9.81
  input_level: attitude
  drag:
  - 0.4
  - 0.4
  - 0.2
  inner_loop:
    order: 1
    tau:
    - 0.23
    - 0.23
    gain:
    - 1.0
    - 1.0
    omega_n:
    - 9.486833
    - 9.486833
    zeta:
    - 1.0540926
    - 1.0540926
    accel_tau:
    - 0.23
    - 0.23
    - 0.03
  disturbance:
    bias:
    - 0.0
    - 0.0
    - 0.0
    bound:
    - 0.6
    - 0.6
    - 0.4
    quantile: 0.95
  flight_controller:
    attitude_p:
    - 4.5
    - 4.5
    - 2.0
    rate_p:
    - 20.0
    - 20.0
    - 10.0
    max_torque:
    - 0.6
    - 0.6
    - 0.1
    max_thrust: 25.0
    min_thrust: 1.0
    thrust_tau: 0.03
    max_tilt_deg: 35.0
falsify:
  case:
    k: 0
    method: cma
    objective: -0.6627783129407891
    mitigated_margin: -0.6627783129407891
    all_plans_safe: 1
    parameters:
      ego_speed: 7.739244698294262
      position_noise: 0.12467241011382854
      velocity_noise: 0.03841342850241653
      wind:
      - 4.0238905790938695
      - 0.27043252730281775
      - 0.0
      gust_sigma: 1.2503053841799523
      gust_seed: 862292294
      track_delay: 0.0
      drop: 0.0
      intruders:
      - kind: vertical
        course: -172.91113690613315
        climb: -24.94266489687096
        speed: 4.803735435302534
        cpa_time: 7.614674707865362
        miss: 1.0176417766069832
        miss_angle: 155.35770768254375
        manoeuvre_start: 1.5200445562852005
        manoeuvre_accel:
        - -0.02696698706493664
        - -0.14134410442730425
        - -0.05775287831320675
    flight:
      weaken:
        separation: 0.4
        prediction: 0.05
      physics_dt: 0.01
      rate: 4.0
      plan_every: 1
      duration: 18.0
      track_delay: 0.0
      drop: 0.0
      verify_samples: 2
      max_solves: 30
      deadline: null
      clear_margin: 1.0
      clear_time: 1.0
      not_before: 7.614674707865362
      manoeuvres:
      - start: 1.5200445562852005
        accel:
        - -0.02696698706493664
        - -0.14134410442730425
        - -0.05775287831320675
    design:
      status: safe
      verified_margin_m: 19.309513115075244
