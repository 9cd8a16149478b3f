"""rosbag2 recordings (MCAP or sqlite3) of the package's own topics, read with rosbags alone (no
ROS needed): the odometry (nav_msgs/Odometry, pose in the world ENU, twist in the body, as the
sim publishes it) and the commands (`cmd`: sensor_msgs/JointState thrust N, roll, pitch, yaw at the
attitude level; geometry_msgs/AccelStamped at the acceleration level). Times are the messages'
header stamps. A recording has no land detector and no reset counters: the ground is told from
height and speed (core.identify.series), and an estimate that jumps is not marked.
`write_bag` writes LogStreams in that form (test logs)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.quadrotor import euler_zyx_from_rotation, quat_to_rotation, rotation_from_euler_zyx, \
    rotation_to_quat
from reach_ca.core.identify.series import LogStreams, Stream

__all__ = ["read_bag_log", "write_bag", "ODOM_TOPICS", "CMD_TOPIC"]

ODOM_TOPICS = ("/odom", "/truth/ego")       # the estimate first: what a flight controller logs
CMD_TOPIC = "/cmd"


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _odometry(msgs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t (N,), attitude (N, 3), local (N, 8)) from Odometry messages."""
    t = np.array([_stamp(m) for m in msgs])
    q = np.array([[m.pose.pose.orientation.w, m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                   m.pose.pose.orientation.z] for m in msgs])
    p = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for m in msgs])
    vb = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z] for m in msgs])
    r = quat_to_rotation(q)
    v = np.einsum("nij,nj->ni", r, vb)                   # twist is in the body: to the world
    ok = np.all(np.isfinite(p), axis=1).astype(float)
    return t, euler_zyx_from_rotation(r), np.column_stack([p, v, ok, np.ones(len(t))])


def _commands(msgs, notes: list) -> dict:
    """Streams from the `cmd` messages of either level."""
    if not msgs:
        return {}
    t = np.array([_stamp(m) for m in msgs])
    if hasattr(msgs[0], "accel"):
        a = np.array([[m.accel.linear.x, m.accel.linear.y, m.accel.linear.z] for m in msgs])
        notes.append(f"acceleration setpoint: {CMD_TOPIC} (AccelStamped, world)")
        return {"accel_setpoint": Stream(t, a, f"{CMD_TOPIC} accel")}
    rows = []
    for m in msgs:
        names = list(m.name)
        if not all(k in names for k in ("thrust", "roll", "pitch", "yaw")):
            raise InvalidInput(f"{CMD_TOPIC}: JointState names {names}; expected thrust, roll, pitch, yaw")
        rows.append([m.position[names.index(k)] for k in ("thrust", "roll", "pitch", "yaw")])
    rows = np.asarray(rows, dtype=float)
    notes.append(f"attitude setpoint and thrust (N): {CMD_TOPIC} (JointState thrust, roll, pitch, yaw)")
    return {"setpoint": Stream(t, rows[:, 1:4], f"{CMD_TOPIC} roll, pitch, yaw"),
            "thrust": Stream(t, rows[:, 0], f"{CMD_TOPIC} thrust")}


def read_bag_log(path) -> LogStreams:
    """The LogStreams of a rosbag2 directory (or its .mcap / .db3 file). InvalidInput when it is
    not a readable bag."""
    from rosbags.highlevel import AnyReader

    p = Path(path)
    bag = p.parent if p.is_file() and (p.parent / "metadata.yaml").is_file() else p
    ts = _typestore()
    try:
        with AnyReader([bag], default_typestore=ts) as reader:
            by_topic: dict = {}
            wanted = [c for c in reader.connections if c.topic in ODOM_TOPICS + (CMD_TOPIC,)]
            for conn, _t, raw in reader.messages(connections=wanted):
                by_topic.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    except Exception as exc:
        raise InvalidInput(f"{p}: not a readable rosbag2 recording ({type(exc).__name__}: {exc})") from exc
    notes: list = []
    streams: dict = {}
    odom = next((k for k in ODOM_TOPICS if by_topic.get(k)), None)
    if odom is not None:
        t, att, local = _odometry(by_topic[odom])
        streams["attitude"] = Stream(t, att, f"{odom} orientation")
        streams["local"] = Stream(t, local, f"{odom} pose, twist")
        notes.append(f"attitude, position, velocity: {odom} (nav_msgs/Odometry)")
    streams.update(_commands(by_topic.get(CMD_TOPIC, []), notes))
    return LogStreams(thrust_unit="N", source=str(p), notes=tuple(notes), **streams)


def write_bag(path, logs: LogStreams, odom_topic: str = "/odom") -> Path:
    """Write LogStreams as the package records them (odometry with the twist in the body, the
    attitude-level `cmd`), MCAP storage. For test logs."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = _typestore()
    odo, js = ts.types["nav_msgs/msg/Odometry"], ts.types["sensor_msgs/msg/JointState"]
    hdr, stamp_t = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    g = ts.types
    with Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_odom = w.add_connection(odom_topic, odo.__msgtype__, typestore=ts)
        c_cmd = w.add_connection(CMD_TOPIC, js.__msgtype__, typestore=ts)
        r = rotation_from_euler_zyx(logs.attitude.values[:, 0], logs.attitude.values[:, 1], logs.attitude.values[:, 2])
        quat = rotation_to_quat(r)
        loc = logs.local.values
        for i, t in enumerate(logs.local.t):
            stamp = stamp_t(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)) % 1_000_000_000)
            vb = r[i].T @ loc[i, 3:6]
            msg = odo(header=hdr(stamp=stamp, frame_id="map"), child_frame_id="base_link",
                      pose=g["geometry_msgs/msg/PoseWithCovariance"](
                          pose=g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](*loc[i, 0:3]),
                                                           orientation=g["geometry_msgs/msg/Quaternion"](
                                                               x=quat[i, 1], y=quat[i, 2], z=quat[i, 3], w=quat[i, 0])),
                          covariance=np.zeros(36)),
                      twist=g["geometry_msgs/msg/TwistWithCovariance"](
                          twist=g["geometry_msgs/msg/Twist"](linear=g["geometry_msgs/msg/Vector3"](*vb),
                                                             angular=g["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)),
                          covariance=np.zeros(36)))
            w.write(c_odom, int(t * 1e9), ts.serialize_cdr(msg, odo.__msgtype__))
        thrust = logs.thrust.values[np.clip(np.searchsorted(logs.thrust.t, logs.setpoint.t, side="right") - 1, 0,
                                            len(logs.thrust) - 1), 0]
        for i, t in enumerate(logs.setpoint.t):
            stamp = stamp_t(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)) % 1_000_000_000)
            sp = logs.setpoint.values[i]
            msg = js(header=hdr(stamp=stamp, frame_id="base_link"), name=["thrust", "roll", "pitch", "yaw"],
                     position=np.array([thrust[i], sp[0], sp[1], sp[2]]), velocity=np.zeros(0), effort=np.zeros(0))
            w.write(c_cmd, int(t * 1e9), ts.serialize_cdr(msg, js.__msgtype__))
    return Path(path)
