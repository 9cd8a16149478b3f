"""PX4 topics to LogStreams: one mapping for ULog files (pyulog) and ulog2csv's CSV files alike.

Both readers hand over {topic: {field: array}} (pyulog's field names: 'q[0]', 'thrust_body[2]',
'timestamp' in microseconds). PX4 is NED with FRD bodies; the package is ENU with FLU bodies:
p_enu = (y, x, -z), and R_enu_flu = T R_ned_frd F with T the NED to ENU swap and F = diag(1, -1, -1).

Topic and field names changed over PX4's versions; what is taken, newest first:

- attitude: vehicle_attitude q[0..3] (quat_reset_counter, where logged, ends a segment at a reset);
- attitude setpoint: vehicle_attitude_setpoint q_d[0..3]; older logs without q_d: roll_body,
  pitch_body, yaw_body;
- thrust (normalised): vehicle_attitude_setpoint thrust_body[2] (negative up); older: its thrust;
  else vehicle_thrust_setpoint xyz[2]; else actuator_controls_0 control[3];
- position, velocity: vehicle_local_position x, y, z, vx, vy, vz with xy_valid and z_valid
  (position), v_xy_valid and v_z_valid (velocity); its xy/z/vxy/vz reset counters;
- acceleration setpoint: vehicle_local_position_setpoint acceleration[0..2]; older acc_x, acc_y,
  acc_z; else trajectory_setpoint acceleration[0..2];
- ground: vehicle_land_detected landed.
"""

from __future__ import annotations

import numpy as np

from reach_ca.core.dynamics.quadrotor import (euler_zyx_from_rotation, quat_to_rotation, rotation_from_euler_zyx,
                                              rotation_to_quat)
from reach_ca.core.identify.series import LogStreams, Stream

__all__ = ["px4_streams", "px4_topics", "TOPICS", "ned_to_enu_euler"]

# Every topic any quantity may come from (the readers load only these).
TOPICS = ("vehicle_attitude", "vehicle_attitude_setpoint", "vehicle_local_position", "vehicle_thrust_setpoint",
          "actuator_controls_0", "vehicle_local_position_setpoint", "trajectory_setpoint", "vehicle_land_detected")

_SWAP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FLIP = np.diag([1.0, -1.0, -1.0])


def ned_to_enu_euler(q_ned) -> np.ndarray:
    """(N, 3) ZYX roll, pitch, yaw (rad) of body FLU in ENU from PX4 quaternions (N, 4) (w, x, y,
    z), FRD body to NED."""
    r = _SWAP @ quat_to_rotation(np.asarray(q_ned, dtype=float)) @ _FLIP
    return euler_zyx_from_rotation(r)


def _vec(fields: dict, names) -> np.ndarray | None:
    if not all(n in fields for n in names):
        return None
    return np.column_stack([np.asarray(fields[n], dtype=float) for n in names])


def _time(fields: dict) -> np.ndarray:
    return np.asarray(fields["timestamp"], dtype=float) * 1e-6


def _attitude(topics: dict, notes: list) -> tuple[Stream | None, Stream | None]:
    f = topics.get("vehicle_attitude")
    q = None if f is None else _vec(f, [f"q[{i}]" for i in range(4)])
    if q is None:
        return None, None
    ok = np.linalg.norm(q, axis=1) > 0.5
    t = _time(f)[ok]
    notes.append("attitude: vehicle_attitude q")
    resets = Stream(t, f["quat_reset_counter"][ok], "vehicle_attitude quat_reset_counter") \
        if "quat_reset_counter" in f else None
    return Stream(t, ned_to_enu_euler(q[ok]), "vehicle_attitude q"), resets


def _setpoint(topics: dict, notes: list) -> Stream | None:
    f = topics.get("vehicle_attitude_setpoint")
    if f is None:
        return None
    q = _vec(f, [f"q_d[{i}]" for i in range(4)])
    if q is not None and np.any(np.linalg.norm(q, axis=1) > 0.5):
        ok = np.linalg.norm(q, axis=1) > 0.5
        notes.append("attitude setpoint: vehicle_attitude_setpoint q_d")
        return Stream(_time(f)[ok], ned_to_enu_euler(q[ok]), "vehicle_attitude_setpoint q_d")
    eul = _vec(f, ["roll_body", "pitch_body", "yaw_body"])
    if eul is None:
        return None
    # Roll, pitch, yaw of FRD in NED; as a rotation, the same conversion as the quaternion's.
    half = 0.5 * eul
    cr, sr, cp, sp, cy, sy = (np.cos(half[:, 0]), np.sin(half[:, 0]), np.cos(half[:, 1]), np.sin(half[:, 1]),
                              np.cos(half[:, 2]), np.sin(half[:, 2]))
    q = np.column_stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                         cr * cp * sy - sr * sp * cy])
    notes.append("attitude setpoint: vehicle_attitude_setpoint roll_body, pitch_body, yaw_body")
    return Stream(_time(f), ned_to_enu_euler(q), "vehicle_attitude_setpoint roll/pitch/yaw_body")


def _thrust(topics: dict, notes: list) -> Stream | None:
    choices = (("vehicle_attitude_setpoint", "thrust_body[2]", -1.0), ("vehicle_attitude_setpoint", "thrust", 1.0),
               ("vehicle_thrust_setpoint", "xyz[2]", -1.0), ("actuator_controls_0", "control[3]", 1.0))
    for topic, name, sign in choices:
        f = topics.get(topic)
        if f is not None and name in f and np.any(np.asarray(f[name], dtype=float) != 0):
            notes.append(f"thrust: {topic} {name} (normalised)")
            return Stream(_time(f), sign * np.asarray(f[name], dtype=float), f"{topic} {name}")
    return None


def _local(topics: dict, notes: list) -> tuple[Stream | None, Stream | None]:
    f = topics.get("vehicle_local_position")
    xyz, vel = (None, None) if f is None else (_vec(f, ["x", "y", "z"]), _vec(f, ["vx", "vy", "vz"]))
    if xyz is None or vel is None:
        return None, None
    n = len(xyz)

    def flag(*names):
        vals = [np.asarray(f[k], dtype=float) > 0.5 for k in names if k in f]
        return np.logical_and.reduce(vals) if vals else np.ones(n, dtype=bool)
    p_ok = flag("xy_valid", "z_valid") & np.all(np.isfinite(xyz), axis=1)
    v_ok = flag("v_xy_valid", "v_z_valid") & np.all(np.isfinite(vel), axis=1)
    enu = lambda a: np.column_stack([a[:, 1], a[:, 0], -a[:, 2]])   # noqa: E731 - one line, used twice
    local = np.column_stack([np.nan_to_num(enu(xyz)), np.nan_to_num(enu(vel)), p_ok, v_ok])
    counters = [k for k in ("xy_reset_counter", "z_reset_counter", "vxy_reset_counter", "vz_reset_counter") if k in f]
    notes.append("position, velocity: vehicle_local_position" + (f" (resets: {', '.join(counters)})" if counters else ""))
    resets = Stream(_time(f), _vec(f, counters), "vehicle_local_position reset counters") if counters else None
    return Stream(_time(f), local, "vehicle_local_position"), resets


def _accel_setpoint(topics: dict, notes: list) -> Stream | None:
    choices = (("vehicle_local_position_setpoint", [f"acceleration[{i}]" for i in range(3)]),
               ("vehicle_local_position_setpoint", ["acc_x", "acc_y", "acc_z"]),
               ("trajectory_setpoint", [f"acceleration[{i}]" for i in range(3)]))
    for topic, names in choices:
        f = topics.get(topic)
        a = None if f is None else _vec(f, names)
        if a is not None and np.any(np.isfinite(a)):
            ok = np.all(np.isfinite(a), axis=1)
            notes.append(f"acceleration setpoint: {topic} {names[0][:-3] if '[' in names[0] else 'acc_x/y/z'}")
            return Stream(_time(f)[ok], np.column_stack([a[ok, 1], a[ok, 0], -a[ok, 2]]), topic)
    return None


def _merge_resets(*streams: Stream | None) -> Stream | None:
    """One counter stream that changes whenever any of `streams` does (summed on their union of times)."""
    present = [s for s in streams if s is not None and len(s) > 1]
    if not present:
        return None
    t = np.unique(np.concatenate([s.t for s in present]))
    total = np.zeros(len(t))
    for s in present:
        i = np.clip(np.searchsorted(s.t, t, side="right") - 1, 0, len(s) - 1)
        total += np.sum(s.values[i], axis=1)
    return Stream(t, total, "reset counters")


def px4_streams(topics: dict, source: str) -> LogStreams:
    """LogStreams from PX4 topics {name: {field: array}} (module docstring)."""
    notes: list = []
    attitude, att_resets = _attitude(topics, notes)
    local, loc_resets = _local(topics, notes)
    landed = None
    f = topics.get("vehicle_land_detected")
    if f is not None and "landed" in f:
        landed = Stream(_time(f), np.asarray(f["landed"], dtype=float), "vehicle_land_detected landed")
        notes.append("ground: vehicle_land_detected landed")
    return LogStreams(attitude=attitude, setpoint=_setpoint(topics, notes), thrust=_thrust(topics, notes),
                      accel_setpoint=_accel_setpoint(topics, notes), local=local,
                      resets=_merge_resets(att_resets, loc_resets), landed=landed, thrust_unit="normalised",
                      source=source, notes=tuple(notes))


def _quat_ned(euler_enu) -> np.ndarray:
    """PX4 quaternions (N, 4), FRD to NED, of ENU/FLU ZYX angles (N, 3)."""
    r = rotation_from_euler_zyx(euler_enu[:, 0], euler_enu[:, 1], euler_enu[:, 2])
    return rotation_to_quat(_SWAP @ r @ _FLIP)


def _held_at(stream: Stream, t: np.ndarray) -> np.ndarray:
    return stream.values[np.clip(np.searchsorted(stream.t, t, side="right") - 1, 0, len(stream.t) - 1)]


def px4_topics(logs: LogStreams, max_thrust: float) -> dict:
    """The inverse of px4_streams for writing test logs: {topic: {field: array}} as a PX4 v1.14
    log has them (timestamps in microseconds, NED/FRD, thrust normalised to `max_thrust` N)."""
    us = lambda t: np.round(np.asarray(t) * 1e6)        # noqa: E731
    att, sp, loc = logs.attitude, logs.setpoint, logs.local
    out = {"vehicle_attitude": {"timestamp": us(att.t), **{f"q[{i}]": c for i, c in enumerate(_quat_ned(att.values).T)},
                                "quat_reset_counter": np.zeros(len(att))}}
    thrust = _held_at(logs.thrust, sp.t)[:, 0]
    if logs.thrust_unit == "N":
        thrust = thrust / max_thrust
    q_d = {f"q_d[{i}]": c for i, c in enumerate(_quat_ned(sp.values).T)}
    out["vehicle_attitude_setpoint"] = {"timestamp": us(sp.t), **q_d,
                                        "thrust_body[0]": 0 * thrust, "thrust_body[1]": 0 * thrust,
                                        "thrust_body[2]": -thrust}
    v = loc.values
    ned = lambda a: (a[:, 1], a[:, 0], -a[:, 2])         # noqa: E731
    x, y, z = ned(v[:, 0:3])
    vx, vy, vz = ned(v[:, 3:6])
    zeros = np.zeros(len(loc))
    out["vehicle_local_position"] = {"timestamp": us(loc.t), "x": x, "y": y, "z": z, "vx": vx, "vy": vy, "vz": vz,
                                     "xy_valid": v[:, 6], "z_valid": v[:, 6], "v_xy_valid": v[:, 7],
                                     "v_z_valid": v[:, 7], "xy_reset_counter": zeros, "z_reset_counter": zeros,
                                     "vxy_reset_counter": zeros, "vz_reset_counter": zeros}
    if logs.accel_setpoint is not None:
        a = logs.accel_setpoint
        ax, ay, az = ned(a.values)
        out["vehicle_local_position_setpoint"] = {"timestamp": us(a.t), "acceleration[0]": ax, "acceleration[1]": ay,
                                                  "acceleration[2]": az}
    if logs.landed is not None:
        out["vehicle_land_detected"] = {"timestamp": us(logs.landed.t), "landed": logs.landed.values[:, 0]}
    return out
