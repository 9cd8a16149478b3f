"""Identification on logs of rotorpy, an independent multirotor simulator with rotor aerodynamics:
the attitude loop's time constant within 10 % and the horizontal drag within 15 % of what
rotorpy's parameters imply (reach_ca.logs.rotorpy_log). Skipped without rotorpy."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rotorpy")

from reach_ca.core.identify.identify import IdentifyOptions, identify
from reach_ca.core.identify.series import align
from reach_ca.logs.rotorpy_log import fly_rotorpy, rotorpy_truth


@pytest.mark.slow
def test_identify_recovers_rotorpy_s_attitude_loop_and_horizontal_drag():
    logs, samples = fly_rotorpy(40.0, wind=(2.0, 1.0, 0.0), seed=5)
    truth = rotorpy_truth(samples)
    ident = identify([align(logs)], IdentifyOptions(min_airborne=20.0))
    for fit in ident.loops:
        assert fit.tau == pytest.approx(truth["tau"], rel=0.10), fit
    np.testing.assert_allclose(ident.translation.drag[:2], truth["drag"][:2], rtol=0.15)
