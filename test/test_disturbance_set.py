"""The disturbance set W of a vehicle file (core.dynamics.disturbance)."""

import numpy as np
import pytest

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.dynamics.models import Vehicle


def test_a_vehicle_without_a_disturbance_section_carries_none():
    v = Vehicle.from_dict({"mass": 1.0, "inertia": [0.01, 0.01, 0.02]})
    assert v.disturbance.is_zero


def test_the_vehicle_file_form_round_trips_and_reads_bound_as_semi_axes():
    d = Disturbance.from_dict({"bias": [0.1, 0.0, -0.2], "bound": [0.4, 0.3, 0.2], "quantile": 0.99})
    assert np.allclose(d.shape, np.diag([0.16, 0.09, 0.04]))
    again = Disturbance.from_dict(d.to_dict())
    assert np.allclose(again.center, d.center) and np.allclose(again.shape, d.shape) and again.quantile == 0.99
    assert np.allclose(Disturbance.from_dict({"bound": 0.5}).semi_axes, 0.5)


@pytest.mark.parametrize("data, words", [
    ({"bound": [0.4, 0.3]}, "three"),
    ({"bound": -1.0}, ">= 0"),
    ({"bound": 0.4, "shape": np.eye(3).tolist()}, "not both"),
    ({"bound": 0.4, "quantile": 1.5}, "(0, 1]"),
    ({"bond": 0.4}, "unknown keys"),
    ({"shape": [[1, 2, 0], [0, 1, 0], [0, 0, 1]]}, "symmetric"),
])
def test_a_bad_disturbance_section_is_refused_with_what_was_expected(data, words):
    with pytest.raises(InvalidInput, match="disturbance") as err:
        Disturbance.from_dict(data)
    assert words in str(err.value)


def test_widened_contains_the_minkowski_sum_by_sampling():
    rng = np.random.default_rng(3)
    a = Disturbance(np.zeros(3), np.diag([0.16, 0.04, 0.01]))
    extra = np.array([[0.05, 0.02, 0.0], [0.02, 0.03, 0.0], [0.0, 0.0, 0.2]])
    wide = a.widened(extra).ellipsoid()
    for _ in range(200):
        l = rng.normal(size=3)
        summed = np.sqrt(l @ a.shape @ l) + np.sqrt(l @ extra @ l)
        assert wide.support(l) >= summed - 1e-12


def test_rotation_moves_centre_and_shape_together():
    psi = 0.7
    r = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    d = Disturbance(np.array([1.0, 0, 0]), np.diag([0.25, 0.01, 0.0]))
    rot = d.rotated(r)
    l = np.array([0.3, -0.4, 0.5])
    assert np.isclose(rot.ellipsoid().support(l), d.ellipsoid().support(r.T @ l))
