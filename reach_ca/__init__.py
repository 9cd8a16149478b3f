"""reach_ca: reachability-based collision avoidance with time-varying control sets.

The public API (no ROS needed):

    Ellipsoid(center, shape)                      a set E(c, M) with support functions
    LinearModel(A, B), quadrotor_hover_model(mass, inertia, g=9.81)
    ControlTube.constant(ubar, dt, steps)         the sets U_k = E(q_k, alpha_k Mbar)
    ReachTube(model, initial, controls)           .support(directions, t), exact at any t
    load_scenario(path), design(scenario)         a whole offline design, verified
"""

import os
import sys

# reach_ca's matrices are small (10 states, a few hundred rows): BLAS worker threads only add
# latency, and on a loaded machine a lot of it (measured on a 2-core machine at load 3: a
# (160 x 10) @ (10 x 960) product took 24 ms with OpenBLAS's default threads, 0.08 ms with one;
# the N = 40, 4-intruder update went from 157 to 51 ms). So unless the user chose otherwise, and
# only if numpy is not loaded yet (then it is too late and we leave it alone), one thread.
if "numpy" not in sys.modules:
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.design.designer import ControlSetDesigner, Design, DesignSettings
from reach_ca.core.sets.ellipsoid import Ellipsoid, EllipsoidSum, tight_external_ellipsoid
from reach_ca.core.scenarios.encounter import DesignReport, design, predict_intruders
from reach_ca.core.base.errors import InvalidInput, ReachCaError, SolverFailure
from reach_ca.core.tubes.intruder import IntruderTube, PredictionSettings, predict
from reach_ca.core.dynamics.models import LinearModel, Vehicle, constant_velocity_model, discretise, quadrotor_hover_model
from reach_ca.core.tubes.reach import ReachTube
from reach_ca.core.scenarios.scenario import Scenario, load_scenario
from reach_ca.core.tubes.tracks import EgoEstimate, Track
from reach_ca.core.design.verify import SeparationReport, verify_separation

__version__ = "0.1.0"

__all__ = [
    "ControlTube", "ControlSetDesigner", "Design", "DesignSettings", "DesignReport", "Ellipsoid",
    "EllipsoidSum", "tight_external_ellipsoid", "design", "predict_intruders", "InvalidInput",
    "ReachCaError", "SolverFailure", "IntruderTube", "PredictionSettings", "predict", "LinearModel",
    "Vehicle", "constant_velocity_model", "discretise", "quadrotor_hover_model", "ReachTube",
    "Scenario", "load_scenario", "EgoEstimate", "Track", "SeparationReport", "verify_separation",
]
