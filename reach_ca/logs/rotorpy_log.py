"""Flights of rotorpy (an independent multirotor simulator with rotor aerodynamics; the optional
extra 'rotorpy') as flight logs, and the truth its parameters imply.

The AscTec Hummingbird of rotorpy (`hummingbird_params`) flies rotorpy's own SE(3) controller
along a Lissajous figure (up to `amplitude` m/s on each axis) with collective thrust and
attitude commands (`cmd_ctatt`): the attitude loop is rotorpy's, M = J (-kp_att e_R - kd_att w),
the forces are its blade-element ones (rotor thrust k_eta w^2 per rotor, rotor drag H = -w k_d v
per rotor, induced inflow k_z, translational lift k_h, parasitic drag c_D |v| v, motor lag
tau_m). Random steps are added to the attitude setpoint (`excitation` rad) and the thrust (a
fraction `thrust_excitation`), as a system-identification flight has: the vertical fit needs the
thrust to vary more than the translational lift does.

The truth, derived from the parameters:
- inner loop: theta'' = kp (theta_c - theta) - kd theta', so omega_n = sqrt(kp_att),
  zeta = kd_att / (2 omega_n), and the first-order equivalent (the sum of the two time
  constants, the first-order model with the same delay) tau = 2 zeta / omega_n = kd_att / kp_att;
- drag: the rotor drag of four rotors at hover speed w_h = sqrt(m g / (4 k_eta)) is linear,
  4 k_d w_h / m per horizontal axis and 4 k_z w_h / m vertically; the parasitic drag c_D |v| v / m
  is not, and its least-squares linear equivalent over the flown airspeeds is
  c_D sum(|v| v_j^2) / sum(v_j^2) / m; the truth is their sum.
"""

from __future__ import annotations

import numpy as np

from reach_ca.core.identify.series import LogStreams, Stream

__all__ = ["fly_rotorpy", "rotorpy_truth"]


def _quat_xyzw_to_euler(q) -> np.ndarray:
    from reach_ca.core.dynamics.quadrotor import euler_zyx_from_rotation, quat_to_rotation
    q = np.atleast_2d(q)
    return euler_zyx_from_rotation(quat_to_rotation(np.column_stack([q[:, 3], q[:, 0:3]])))


def _excite(rng, q_xyzw: np.ndarray, kick: np.ndarray) -> np.ndarray:
    """The setpoint rotated by small roll and pitch steps (body axes)."""
    from scipy.spatial.transform import Rotation
    return (Rotation.from_quat(q_xyzw) * Rotation.from_euler("xyz", [kick[0], kick[1], 0.0])).as_quat()


def fly_rotorpy(duration: float = 60.0, wind=(0.0, 0.0, 0.0), seed: int = 0, rate: float = 100.0,
                excitation: float = 0.03, amplitude: float = 3.0, thrust_excitation: float = 0.15
                ) -> tuple[LogStreams, dict]:
    """(the flight as LogStreams with thrust in N, the state samples for the truth)."""
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.trajectories.lissajous_traj import TwoDLissajous
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    rng = np.random.default_rng(seed)
    traj = TwoDLissajous(A=amplitude, B=amplitude / 2, a=1, b=2, delta=0, height=10.0, yaw_bool=True)
    vehicle = Multirotor(quad_params, control_abstraction="cmd_ctatt", aero=True)
    controller = SE3Control(quad_params)
    start = traj.update(0.0)
    w_h = np.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
    state = {"x": np.array(start["x"], float), "v": np.array(start["x_dot"], float), "q": np.array([0, 0, 0, 1.0]),
             "w": np.zeros(3), "wind": np.asarray(wind, float), "rotor_speeds": np.full(4, w_h)}
    dt = 1.0 / rate
    rec = {k: [] for k in ("t", "x", "v", "q", "q_sp", "thrust")}
    kick, push = np.zeros(2), 0.0
    for i in range(int(duration * rate)):
        t = i * dt
        if i % int(0.3 * rate) == 0:
            kick = rng.normal(0.0, excitation, 2)
            push = rng.normal(0.0, thrust_excitation)
        ctrl = controller.update(t, state, traj.update(t))
        ctrl["cmd_q"] = _excite(rng, ctrl["cmd_q"], kick)
        ctrl["cmd_thrust"] = ctrl["cmd_thrust"] * (1.0 + push)
        for k, v in (("t", t), ("x", state["x"]), ("v", state["v"]), ("q", state["q"]), ("q_sp", ctrl["cmd_q"]),
                     ("thrust", ctrl["cmd_thrust"])):
            rec[k].append(np.array(v, dtype=float))
        state["wind"] = np.asarray(wind, float)
        state = vehicle.step(state, ctrl, dt)
    rec = {k: np.asarray(v) for k, v in rec.items()}
    t = rec["t"]
    ones = np.ones(len(t))
    logs = LogStreams(attitude=Stream(t, _quat_xyzw_to_euler(rec["q"]), "rotorpy state q"),
                      setpoint=Stream(t, _quat_xyzw_to_euler(rec["q_sp"]), "rotorpy cmd_q"),
                      thrust=Stream(t, rec["thrust"], "rotorpy cmd_thrust"),
                      local=Stream(t, np.column_stack([rec["x"], rec["v"], ones, ones]), "rotorpy state x, v"),
                      landed=Stream(t, np.zeros(len(t)), "airborne throughout"), thrust_unit="N", source="rotorpy",
                      notes=("rotorpy hummingbird, cmd_ctatt, aero on",))
    return logs, {"velocity": rec["v"], "wind": np.asarray(wind, float)}


def rotorpy_truth(samples: dict) -> dict:
    """The inner loop and the linear drag the parameters imply (module docstring), for the
    airspeeds in `samples` (fly_rotorpy's second value)."""
    from rotorpy.vehicles.hummingbird_params import quad_params as p
    m = p["mass"]
    w_h = np.sqrt(m * 9.81 / (4 * p["k_eta"]))
    air = samples["velocity"] - samples["wind"]
    speed = np.linalg.norm(air, axis=1)
    cd = np.array([p["c_Dx"], p["c_Dy"], p["c_Dz"]])
    parasitic = cd * np.sum(speed[:, None] * air**2, axis=0) / np.maximum(np.sum(air**2, axis=0), 1e-12) / m
    rotor = 4 * w_h * np.array([p["k_d"], p["k_d"], p["k_z"]]) / m
    wn = np.sqrt(p["kp_att"])
    return {"tau": p["kd_att"] / p["kp_att"], "omega_n": wn, "zeta": p["kd_att"] / (2 * wn),
            "drag": rotor + parasitic, "rotor_drag": rotor, "parasitic_drag": parasitic, "max_thrust":
            4 * p["k_eta"] * p["rotor_speed_max"] ** 2, "mass": m}
