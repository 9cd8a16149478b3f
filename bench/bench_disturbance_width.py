#!/usr/bin/env python
"""What the disturbance W adds to the ego tube's half-width at 5 s, with the ancillary feedback
and open loop, for a vehicle file's W (default: the shipped small quadrotor) at the realistic
scenarios' bound (N = 25, dt = 0.2 s), at hover, 5 and 8 m/s; and the feedback's tightening.

Target (reported): the part due to the disturbance with the feedback <= 1.0 m.

Run: .venv/bin/python bench/bench_disturbance_width.py [--vehicle config/vehicles/small_quad.yaml]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml

from reach_ca.core.design.feedback import FeedbackSettings, frame_disturbance
from reach_ca.core.dynamics.levels import control_bound, level_model
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.tubes.disturbance_term import tightening, widths

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vehicle", default=str(ROOT / "config" / "vehicles" / "small_quad.yaml"))
    ap.add_argument("--semi-axes", default="3.0,0.2094,0.2094", help="the control bound's semi-axes")
    args = ap.parse_args()
    vehicle = Vehicle.from_dict(yaml.safe_load(Path(args.vehicle).read_text()))
    semi = [float(x) for x in args.semi_axes.split(",")]
    w = vehicle.disturbance
    print(f"vehicle {vehicle.name} ({vehicle.input_level} level), W bound {np.round(w.semi_axes, 3).tolist()} m/s^2, "
          f"quantile {w.quantile}, bias {w.center.tolist()} m/s^2; bound semi-axes {semi}; N = 25, dt = 0.2 s")
    worst = 0.0
    for speed in (0.0, 5.0, 8.0):
        vel = np.array([speed, 0.0, 0.0])
        model = level_model(vehicle, vel)
        ubar = control_bound(vehicle, [0.0, 0.0, 0.0], semi, vel)
        td = frame_disturbance(model, ubar.shape, w, 0.0, FeedbackSettings(mode="on"))
        fb, ol = widths(model, td, 0.2, 25, 8)
        beta = tightening(model, td, ubar.shape, 0.2, 25, 8)
        worst = max(worst, fb)
        print(f"  {speed:4.1f} m/s: disturbance width at 5 s {fb:.3f} m with the feedback, {ol:.3f} m open loop "
              f"({ol / fb:.1f}x); tightening beta max {beta.max():.3f}")
    print(f"TARGET {'MET' if worst <= 1.0 else 'MISSED'}: the disturbance's part of the 5 s half-width with the "
          f"feedback {worst:.3f} m <= 1.0 m")


if __name__ == "__main__":
    main()
