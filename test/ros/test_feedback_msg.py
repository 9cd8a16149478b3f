"""The ancillary feedback at the message boundary (interface.feedback_msg): a plan's feedback
through control_set/feedback and back, the control_set marker that makes a reader that does not
know the convention reject the tube loudly, and refusals of malformed feedback."""

from pathlib import Path

import numpy as np
import pytest

from reach_ca.core.online.ancillary import feedback_of_plan
from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.sim.closed_loop import avoider_for
from reach_ca.interface.contract import LEVEL_JOINTS
from reach_ca.interface.convert import joint_trajectory_to_tube, tube_to_joint_trajectory
from reach_ca.interface.feedback_msg import (FEEDBACK_JOINT, feedback_to_multiarray, mark_feedback,
                                             multiarray_to_feedback, unmark_feedback)
from reach_ca.interface.validation import Rejected

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"


@pytest.fixture(scope="module")
def planned():
    sc = load_scenario(SCENARIOS / "realistic_head_on.yaml")
    av = avoider_for(sc, measure_model=False)
    av.update_ego(sc.ego)
    for tr in sc.tracks:
        av.update_track(tr)
    plan = av.plan(0.0)
    return sc, av, plan


def test_feedback_round_trips(planned):
    _, av, plan = planned
    fb = feedback_of_plan(plan, av.ubar)
    assert fb is not None
    stamp, back = multiarray_to_feedback(feedback_to_multiarray(fb, plan.start + 0.4))
    assert stamp == plan.start + 0.4
    for name in ("A", "B", "E", "w_hat", "gain", "z0", "beta", "ubar_center", "ubar_shape"):
        assert np.array_equal(getattr(back, name), getattr(fb, name)), name
    assert (back.start, back.yaw, back.dt, back.state_names) == (fb.start, fb.yaw, fb.dt, fb.state_names)


def test_a_marked_tube_is_rejected_by_a_reader_that_does_not_know_the_feedback(planned):
    sc, av, plan = planned
    joints = LEVEL_JOINTS["attitude"]
    hover = sc.vehicle.hover_thrust
    msg = mark_feedback(tube_to_joint_trajectory(plan.tube, plan.start, hover, "base_link", joints))
    assert msg.joint_names[-1] == FEEDBACK_JOINT
    with pytest.raises(Rejected) as exc:
        joint_trajectory_to_tube(msg, av.ubar.shape, hover, joints=joints)
    assert exc.value.reason == "joint_names"
    plain, marked = unmark_feedback(msg)
    assert marked and msg.joint_names[-1] == FEEDBACK_JOINT          # the original untouched
    start, tube = joint_trajectory_to_tube(plain, av.ubar.shape, hover, joints=joints)
    assert start == pytest.approx(plan.start) and np.allclose(tube.centers, plan.tube.centers)
    msg.points[3].positions = list(msg.points[3].positions[:-1]) + [2.0]
    with pytest.raises(Rejected, match="feedback version"):
        unmark_feedback(msg)


def test_malformed_feedback_is_refused_with_the_reason(planned):
    _, av, plan = planned
    msg = feedback_to_multiarray(feedback_of_plan(plan, av.ubar), plan.start)
    short = feedback_to_multiarray(feedback_of_plan(plan, av.ubar), plan.start)
    short.data = list(short.data)[:-1]
    short.layout.dim[0].size -= 1
    with pytest.raises(Rejected) as exc:
        multiarray_to_feedback(short)
    assert exc.value.reason == "feedback_layout"
    msg.data = [2.0] + list(msg.data)[1:]
    with pytest.raises(Rejected) as exc:
        multiarray_to_feedback(msg)
    assert exc.value.reason == "feedback_version"
