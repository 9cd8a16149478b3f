"""The commitment message (reach_ca.interface.commitment_msg): a Commitment goes through
std_msgs/Float64MultiArray and comes back with the same numbers bit for bit, and every way a
message can break the contract is refused with a reason and a detail saying what was expected."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from reach_ca.core.online.commitment import Commitment
from reach_ca.core.sim.fleet import fleet_avoider
from reach_ca.core.scenarios.fleet_scenario import load_fleet
from reach_ca.core.tubes.tracks import EgoEstimate
from reach_ca.interface.commitment_msg import FIELDS, TEXT, commitment_to_msg, msg_to_commitment
from reach_ca.interface.validation import Rejected

from test_commitment import UBAR, _tube


def _commitment(seed=0, **kw) -> Commitment:
    rng = np.random.default_rng(seed)
    c = Commitment("uav7", 42, 12.4, _tube(rng), UBAR, False, 0.5, 0.137, 12.45)
    return replace(c, **kw)


def _same(a: Commitment, b: Commitment) -> None:
    assert (a.vehicle_id, a.sequence, a.start, a.renewed, a.allowance, a.model_error, a.sent) == \
           (b.vehicle_id, b.sequence, b.start, b.renewed, b.allowance, b.model_error, b.sent)
    ta, tb = a.tube, b.tube
    for x, y in [(ta.model.A, tb.model.A), (ta.model.B, tb.model.B), (ta.model.C, tb.model.C),
                 (ta.initial.center, tb.initial.center), (ta.initial.shape, tb.initial.shape),
                 (ta.controls.centers, tb.controls.centers), (ta.controls.alpha, tb.controls.alpha),
                 (ta.controls.shape, tb.controls.shape), (a.bound.center, b.bound.center),
                 (a.bound.shape, b.bound.shape)]:
        assert np.array_equal(x, y)                     # bit for bit, not approximately
    assert ta.controls.dt == tb.controls.dt and ta.nodes == tb.nodes
    assert (ta.model.name, ta.model.state_names, ta.model.input_names, ta.model.position) == \
           (tb.model.name, tb.model.state_names, tb.model.input_names, tb.model.position)


@pytest.mark.parametrize("seed", range(5))
def test_a_random_commitment_round_trips_exactly(seed):
    c = _commitment(seed, renewed=bool(seed % 2), sequence=seed * 1000 + 1)
    _same(c, msg_to_commitment(commitment_to_msg(c)))


def test_a_designed_commitment_round_trips_and_predicts_the_same_tube():
    """A commitment a cooperating avoider actually made (swap_4, uav1)."""
    fleet = load_fleet("config/fleets/swap_4.yaml")
    av = fleet_avoider(fleet, 0, True, 0.2)
    sc = fleet.members[0].scenario
    x = np.zeros(10)
    x[:3], x[3:6] = sc.ego.state[:3], sc.ego.state[3:6]
    av.update_ego(EgoEstimate(1.0, x, np.diag([0.01] * 3 + [0.0025] * 3 + [1e-4] * 4)))
    plan = av.plan(1.0)
    assert plan.commitment is not None
    back = msg_to_commitment(commitment_to_msg(plan.commitment))
    _same(plan.commitment, back)
    p, q = plan.commitment.prediction(1.4, 10, 0.3), back.prediction(1.4, 10, 0.3)
    for x, y in zip(p.stacked_sets(0.0, np.arange(11)), q.stacked_sets(0.0, np.arange(11))):
        assert np.array_equal(x, y)


def _broken(edit):
    msg = commitment_to_msg(_commitment())
    edit(msg)
    return msg


def _seg(msg, name):
    return next(d for d in msg.layout.dim if d.label == name or d.label.startswith(name + "="))


def _set(msg, name, values):
    d = _seg(msg, name)
    data = list(msg.data)
    data[d.stride:d.stride + d.size] = values
    msg.data = data


def _bad_shape(msg):
    d = _seg(msg, "bound.shape")
    _set(msg, "bound.shape", [-1.0] * d.size)


@pytest.mark.parametrize("edit, reason, words", [
    (lambda m: setattr(m.layout, "dim", m.layout.dim[:-1]), "commitment_layout", "layout segments"),
    (lambda m: setattr(m, "data", list(m.data)[:-1]), "commitment_layout", "data holds"),
    (lambda m: setattr(m, "data", list(m.data) + [0.0]), "commitment_layout", "expected equal"),
    (lambda m: setattr(_seg(m, "format"), "label", "format=other/9"), "commitment_format", "expected"),
    (lambda m: setattr(_seg(m, "vehicle_id"), "label", "vehicle_id="), "commitment_layout", "vehicle_id"),
    (lambda m: setattr(_seg(m, "vehicle_id"), "label", "vehicle"), "commitment_layout", "expected 'vehicle_id=...'"),
    (lambda m: setattr(_seg(m, "model.B"), "label", "model.X"), "commitment_layout", "'model.B' was expected"),
    (lambda m: setattr(_seg(m, "model.B"), "stride", 3), "commitment_layout", "offset"),
    (lambda m: setattr(m.layout, "data_offset", 4), "commitment_layout", "data_offset"),
    (lambda m: _set(m, "start", [float("nan")]), "non_finite", "'start'"),
    (lambda m: _set(m, "sequence", [2.5]), "commitment_integer", "sequence"),
    (lambda m: _set(m, "renewed", [0.5]), "commitment_integer", "renewed"),
    (lambda m: _set(m, "model.C", [0.5] + [0.0] * (_seg(m, "model.C").size - 1)), "commitment_integer", "model.C"),
    (lambda m: _set(m, "controls.alpha", [2.0] * _seg(m, "controls.alpha").size), "commitment_invalid", "alpha"),
    (_bad_shape, "commitment_invalid", "bound"),
])
def test_a_malformed_message_is_refused_saying_what_was_wrong(edit, reason, words):
    with pytest.raises(Rejected) as err:
        msg_to_commitment(_broken(edit))
    assert err.value.reason == reason
    assert words in err.value.detail
    if reason != "commitment_invalid":       # the core's own messages say what they expected
        assert "expected" in err.value.detail


def test_a_segment_of_the_wrong_size_names_the_dimensions():
    """alpha of N steps but centres of N - 1: the message says which sizes it expected."""
    msg = commitment_to_msg(_commitment())
    dims = list(msg.layout.dim)
    i = [d.label for d in dims].index("controls.centers")
    n_drop = 3
    data = list(msg.data)
    start = dims[i].stride
    del data[start:start + n_drop]
    dims[i].size -= n_drop
    for d in dims[i + 1:]:
        d.stride -= n_drop
    msg.data, msg.layout.dim = data, dims
    with pytest.raises(Rejected) as err:
        msg_to_commitment(msg)
    assert err.value.reason == "commitment_layout" and "controls.centers" in err.value.detail
    assert "N (10) x m (3)" in err.value.detail


def test_the_contract_lists_every_field_once():
    labels = [n for n, _ in FIELDS]
    assert len(set(labels)) == len(labels) and not set(labels) & set(TEXT)
