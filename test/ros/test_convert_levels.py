"""`cmd` and `control_set` messages of every input level through the conversion layer and back."""

import numpy as np
import pytest

from geometry_msgs.msg import AccelStamped, WrenchStamped
from sensor_msgs.msg import JointState

from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.interface.convert import (
    command_to_msg,
    joint_trajectory_to_tube,
    msg_to_command,
    shape_to_multiarray,
    tube_to_joint_trajectory,
)
from reach_ca.interface.contract import COMMAND_TYPES, LEVEL_JOINTS
from reach_ca.interface.stamps import stamp_to_seconds
from reach_ca.interface.validation import Rejected

HOVER = 9.81
COMMANDS = {
    "torque": np.array([0.3, 2e-3, -1e-3]),
    "attitude": np.array([-1.2, 0.15, -0.2]),
    "acceleration": np.array([1.5, -0.5, 0.8]),
}


@pytest.mark.parametrize("level", sorted(COMMANDS))
def test_command_round_trips_at_every_level(level):
    u = COMMANDS[level]
    msg = command_to_msg(level, u, HOVER, 12.25, "base_link", yaw=0.7)
    assert isinstance(msg, COMMAND_TYPES[level])
    assert stamp_to_seconds(msg.header.stamp) == pytest.approx(12.25)
    back, yaw = msg_to_command(level, msg, HOVER)
    np.testing.assert_allclose(back, u, rtol=0, atol=1e-12)
    assert yaw == (pytest.approx(0.7) if level == "attitude" else None)


def test_command_fields_are_the_documented_ones():
    att = command_to_msg("attitude", COMMANDS["attitude"], HOVER, 1.0, "base_link", yaw=0.7)
    assert list(att.name) == ["thrust", "roll", "pitch", "yaw"]
    assert att.position[0] == pytest.approx(HOVER - 1.2)            # absolute thrust, N
    acc = command_to_msg("acceleration", COMMANDS["acceleration"], HOVER, 1.0, "map")
    assert (acc.accel.linear.x, acc.accel.linear.y, acc.accel.linear.z) == (1.5, -0.5, 0.8)
    assert acc.header.frame_id == "map"
    wr = command_to_msg("torque", COMMANDS["torque"], HOVER, 1.0, "base_link")
    assert isinstance(wr, WrenchStamped) and wr.wrench.force.z == pytest.approx(HOVER + 0.3)


def test_bad_commands_are_rejected_with_the_reason():
    bad = JointState(name=["thrust", "roll", "pitch"], position=[1.0, 0.0, 0.0])
    with pytest.raises(Rejected, match="expected \\['thrust', 'roll', 'pitch', 'yaw'\\]") as info:
        msg_to_command("attitude", bad, HOVER)
    assert info.value.reason == "joint_names"
    nan = AccelStamped()
    nan.accel.linear.x = float("nan")
    with pytest.raises(Rejected) as info:
        msg_to_command("acceleration", nan, HOVER)
    assert info.value.reason == "non_finite"


@pytest.mark.parametrize("level", sorted(LEVEL_JOINTS))
def test_control_set_round_trips_with_the_levels_joint_names(level):
    mbar = np.diag([3.0, 0.2, 0.2]) ** 2 if level == "attitude" else np.diag([2.0, 2.0, 1.0]) ** 2
    rng = np.random.default_rng(0)
    centers = rng.normal(size=(6, 3)) * np.sqrt(np.diag(mbar)) * 0.3
    tube = ControlTube(0.2, centers, rng.uniform(0, 1, 6), mbar)
    joints = LEVEL_JOINTS[level]
    msg = tube_to_joint_trajectory(tube, 5.0, HOVER, "base_link", joints)
    assert list(msg.joint_names) == list(joints)
    thrust_offset = HOVER if joints[0] == "thrust" else 0.0
    assert msg.points[0].positions[0] == pytest.approx(centers[0, 0] + thrust_offset)
    start, back = joint_trajectory_to_tube(msg, shape_to_multiarray(mbar), HOVER, joints=joints)
    assert start == pytest.approx(5.0)
    np.testing.assert_allclose(back.centers, tube.centers, atol=1e-12)
    np.testing.assert_allclose(back.alpha, tube.alpha, atol=1e-9)
    other = next(j for lv, j in LEVEL_JOINTS.items() if lv != level)
    with pytest.raises(Rejected) as info:
        joint_trajectory_to_tube(msg, shape_to_multiarray(mbar), HOVER, joints=other)
    assert info.value.reason == "joint_names"
