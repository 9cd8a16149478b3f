"""A known objective without flights, for the tests and for checking the methods and the engine:
the evaluator `sphere` gives the case's point z the objective |z_(0..3) - 1.5|^2 - 1 (m, as if a
margin: below 0 inside the ball of radius 1 around (1.5, 1.5, 1.5, 1.5)), as a row the search takes
like a flight's. It waits REACH_CA_SYNTHETIC_DELAY seconds first (default 0), so evaluations can
be caught in flight on a worker."""

from __future__ import annotations

import os
import time

import numpy as np


def sphere(case, settings, sha: str, weakening=None) -> dict:
    time.sleep(float(os.environ.get("REACH_CA_SYNTHETIC_DELAY", "0")))
    f = float(np.sum((np.array(case.z[:4]) - 1.5) ** 2) - 1.0)
    return {"feasible": 1, "objective": f, "all_plans_safe": 1, "mitigated_margin": f,
            "declared_unsafe_in_advance": 0, "mitigated_violation": int(f < 0), "error": ""}
