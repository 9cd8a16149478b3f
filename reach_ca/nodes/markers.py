"""The avoider's RViz markers: x-y outlines of the ego's and the intruders' tubes, the geofence and
the static obstacles, as one visualization_msgs/MarkerArray (interface.convert.outline_markers).

The tubes of a plan are in its design frame (the heading frame at the plan's yaw, core.levels);
the markers are drawn in the world frame, so every set is rotated by the plan's yaw first.
"""

from __future__ import annotations

import numpy as np
from visualization_msgs.msg import MarkerArray

from reach_ca.core.dynamics.levels import heading_rotation
from reach_ca.core.online.receding import Plan
from reach_ca.core.sets.ellipsoid import EllipsoidSum
from reach_ca.interface.convert import outline_markers

__all__ = ["tube_markers", "EGO_COLOR", "INTRUDER_COLOR", "STATIC_COLOR"]

STATIC_COLOR = (0.9, 0.1, 0.1)
EGO_COLOR = (0.12, 0.47, 0.71)
INTRUDER_COLOR = (0.84, 0.15, 0.16)


def tube_markers(plan: Plan, statics, ego_position, world_frame: str, samples: int) -> MarkerArray:
    """The markers of `plan`: one outline per step k = 0..N of the ego's position set (ns `ego`)
    and of every intruder's (ns `intruder/<id>`) at t_k = k dt, at the height of its set's centre
    and fading with k, then the static constraints' outlines (ns `static/<name>`).

    statics: core.static.StaticConstraints in the world frame (falsy: none). ego_position: (3,)
    m, world, the height the geofence's cross-section is cut at (None: the origin). samples:
    points per outline. InvalidInput (from outline_markers) when an outline is not finite."""
    outlines = _tube_outlines(plan, samples)
    if statics:
        around = np.asarray(ego_position, dtype=float)[:3] if ego_position is not None else np.zeros(3)
        for i, (name, pts) in enumerate(statics.outlines_xy(around, samples=samples)):
            outlines.append((f"static/{name}", i, pts, (*STATIC_COLOR, 1.0)))
    return outline_markers(outlines, world_frame, plan.start)


def _tube_outlines(plan: Plan, samples: int) -> list:
    """(namespace, id, (samples, 3) points in m, rgba) of every step of the plan's tubes."""
    if plan.ego_tube is None:
        return []
    steps = plan.ego_tube.controls.steps
    ks = np.arange(steps + 1)
    sets = [("ego", plan.ego_tube.stacked_sets(0.0, ks, plan.ego_tube.model.C), EGO_COLOR)]
    for it in plan.intruder_tubes:
        sets.append((f"intruder/{it.track_id}", it.stacked_sets(0.0, ks), INTRUDER_COLOR))
    rot = heading_rotation(plan.yaw)
    outlines = []
    for ns, (c, q, w), rgb in sets:
        for k in ks:
            world = EllipsoidSum(rot @ c[k], rot @ q[k] @ rot.T, w[k])
            xy = world.project(np.eye(3)[:2]).outline_2d(samples)
            pts = np.column_stack([xy, np.full(len(xy), world.center[2])])
            fade = 1.0 - 0.7 * k / max(steps, 1)
            outlines.append((ns, int(k), pts, (*rgb, fade)))
    return outlines
