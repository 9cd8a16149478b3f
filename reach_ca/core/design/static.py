"""Static constraints: a geofence, altitude limits and static obstacles (docs/math.md section 13).

All of them are constraints on the support function of the ego's position tube, so they enter
the control-set program as rows of the same form as the separation rows (core.program,
`static_rows`) and the independent verifier checks them like the intruders (`verify_static`).

- A face n'p <= g of the geofence (a convex polytope; a box is six faces) or an altitude limit
  (floor: -z <= -floor, ceiling: z <= ceiling) holds for the whole position set R_p(t) exactly
  when rho(n | R_p(t)) <= g: one row per face and constraint time, exact, on the face normal.
- An obstacle O (a box or an ellipsoid) is kept `clearance` away along a separating direction
  ell chosen per constraint time (like an intruder's): rho(ell | R_p(t)) + clearance <= -rho(-ell | O).
  Any unit ell meeting it proves the sets that far apart, so a poor direction can only cost set
  size, never safety.

Frames: every constraint is given in the world frame (ENU, m); `in_frame(psi)` returns it in the
design frame of yaw psi (p_H = Rz(psi)' p_world, as core.levels rotates the tracks).

Shapes as sums of ellipsoids (what the verifier's and the designer's direction search take): an
ellipsoid E(c, M) is one term; a box is the Minkowski sum of its three edge segments
h_i [-u_i, u_i] = E(0, h_i^2 u_i u_i'), each widened to E(0, h_i^2 u_i u_i' + eps^2 I) with
eps = BOX_EPS so the search's gradients exist. The widened box contains the box (its support is
at most 3 eps larger), so the rows and the verifier are conservative by at most 3 eps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reach_ca.core.base.checks import as_positive, as_vector, check_keys
from reach_ca.core.base.errors import InvalidInput

__all__ = ["Obstacle", "StaticConstraints", "statics_from_dict", "load_statics", "StaticReport", "verify_static",
           "BOX_EPS", "NO_STATICS"]

BOX_EPS = 1e-3  # m: the widening of a box's edge segments (see the module docstring)


def _rz(psi: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class Obstacle:
    """A static obstacle. kind 'box': centre (3,) m, axes (3, 3) whose columns are the box's unit
    edge directions, half (3,) half the edge lengths (m). kind 'ellipsoid': centre (3,) m and
    shape (3, 3) M, the set {x: (x - c)' M^-1 (x - c) <= 1} (semi-axes^2 on the diagonal)."""

    name: str
    kind: str
    center: np.ndarray
    axes: np.ndarray = field(default_factory=lambda: np.eye(3))
    half: np.ndarray = field(default_factory=lambda: np.zeros(3))
    shape: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    def terms(self) -> tuple[np.ndarray, np.ndarray]:
        """The shape as a sum of ellipsoids E(0, Q_p) with weights w_p: (Q (P, 3, 3), w (P,))."""
        if self.kind == "ellipsoid":
            return self.shape[None], np.ones(1)
        u = self.axes.T                                            # (3, 3) rows: edge directions
        q = self.half[:, None, None] ** 2 * u[:, :, None] * u[:, None, :] + BOX_EPS ** 2 * np.eye(3)
        return q, np.ones(3)

    def support(self, ells: np.ndarray) -> np.ndarray:
        """rho(ell | O) for ells (..., 3) (exact for the box and the ellipsoid)."""
        ells = np.asarray(ells, dtype=float)
        if self.kind == "ellipsoid":
            return ells @ self.center + np.sqrt(np.maximum(np.einsum("...i,ij,...j->...", ells, self.shape, ells), 0))
        return ells @ self.center + np.abs(ells @ self.axes) @ self.half

    def nearest(self, points: np.ndarray) -> np.ndarray:
        """The point of O nearest to each of points (T, 3) (the box: exact; the ellipsoid: the
        projection, by bisection on its multiplier)."""
        p = np.asarray(points, dtype=float) - self.center
        if self.kind == "box":
            local = np.clip(p @ self.axes, -self.half, self.half)
            return self.center + local @ self.axes.T
        d, v = np.linalg.eigh(self.shape)
        w = p @ v
        inside = np.sum(w ** 2 / np.maximum(d, 1e-300), axis=-1) <= 1
        lo, hi = np.zeros(len(w)), np.full(len(w), 1.0)

        def g(lam):
            return np.sum(w ** 2 * d / (d + lam[:, None]) ** 2, axis=-1) - 1

        while np.any(g(hi)[~inside] > 0):
            hi = np.where(g(hi) > 0, 2 * hi, hi)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            big = g(mid) > 0
            lo, hi = np.where(big, mid, lo), np.where(big, hi, mid)
        x = w * d / (d + hi[:, None])
        return self.center + np.where(inside[:, None], w, x) @ v.T

    def stacked_sets(self, phase: float, ks):
        """The obstacle at every one of the times ks (the verifier's intruder interface):
        centers (T, 3), shapes (T, P, 3, 3), weights (T, P)."""
        count = len(np.atleast_1d(ks))
        q, w = self.terms()
        return (np.tile(self.center, (count, 1)), np.broadcast_to(q, (count,) + q.shape).copy(),
                np.tile(w, (count, 1)))

    def rotated(self, rot: np.ndarray) -> "Obstacle":
        """The obstacle seen in a frame whose axes are the columns of rot (x_new = rot' x)."""
        return Obstacle(self.name, self.kind, rot.T @ self.center, rot.T @ self.axes, self.half,
                        rot.T @ self.shape @ rot)


@dataclass(frozen=True, eq=False)
class StaticConstraints:
    """normals (K, 3) unit and offsets (K,) m: the faces n_k'p <= g_k the ego's whole position
    set must satisfy (geofence faces and altitude limits, world frame unless `in_frame` was
    applied), face_names (K,); obstacles: Obstacle tuple; clearance (m): the distance kept from
    every face and obstacle (0: touching allowed)."""

    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(0))
    face_names: tuple = ()
    obstacles: tuple = ()
    clearance: float = 0.0

    @property
    def faces(self) -> int:
        return len(self.offsets)

    @property
    def rows(self) -> int:
        """Rows per constraint time in the program: one per face and one per obstacle."""
        return self.faces + len(self.obstacles)

    @property
    def names(self) -> tuple:
        return tuple(self.face_names) + tuple(o.name for o in self.obstacles)

    def __bool__(self) -> bool:
        return self.rows > 0

    def in_frame(self, psi: float) -> "StaticConstraints":
        """The constraints in the design frame of yaw psi (rad): n_H = Rz(psi)' n."""
        if psi == 0.0:
            return self
        rot = _rz(psi)
        return StaticConstraints(self.normals @ rot, self.offsets, self.face_names,
                                 tuple(o.rotated(rot) for o in self.obstacles), self.clearance)

    def face_margins(self, points: np.ndarray) -> np.ndarray:
        """g_k - n_k'p - clearance for points (T, 3): (T, K) (m, < 0: outside)."""
        return self.offsets - np.asarray(points) @ self.normals.T - self.clearance

    def section(self, z: float, center_xy, half: float) -> np.ndarray | None:
        """The fence's horizontal cross-section at height z (m), clipped to the square of
        half-size `half` (m) about center_xy: its corners (V, 2), counter-clockwise, for drawing
        (None without faces, (0, 2) when empty at that height, e.g. outside the altitude limits).
        Brute force over pairs of edges: fences have few faces."""
        if not self.faces:
            return None
        cx, cy = (float(v) for v in np.asarray(center_xy, dtype=float)[:2])
        n = np.concatenate([self.normals[:, :2], np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]])])
        g = np.concatenate([self.offsets - self.normals[:, 2] * z, [cx + half, half - cx, cy + half, half - cy]])
        flat = np.linalg.norm(n, axis=1) < 1e-12
        if np.any(g[flat] < 0):
            return np.zeros((0, 2))
        n, g = n[~flat], g[~flat]
        pts = []
        for i in range(len(n)):
            for j in range(i + 1, len(n)):
                a = n[[i, j]]
                if abs(np.linalg.det(a)) < 1e-12:
                    continue
                x = np.linalg.solve(a, g[[i, j]])
                if np.all(n @ x <= g + 1e-7 * (1 + np.abs(g))):
                    pts.append(x)
        if len(pts) < 3:
            return np.zeros((0, 2))
        pts = np.unique(np.round(np.array(pts), 9), axis=0)
        mid = pts.mean(axis=0)
        return pts[np.argsort(np.arctan2(pts[:, 1] - mid[1], pts[:, 0] - mid[0]))]

    def outlines_xy(self, around, half: float = 100.0, samples: int = 48) -> list:
        """What to draw from above (world frame when the constraints are): [(name, points (k, 3))],
        the fence's cross-section at the height of `around` (3,) clipped to `half` m about it, as
        a closed outline, and each obstacle's horizontal outline at its centre's height."""
        from reach_ca.core.sets.ellipsoid import EllipsoidSum

        around = np.asarray(around, dtype=float)
        out = []
        sec = self.section(float(around[2]), around[:2], half)
        if sec is not None and len(sec):
            closed = np.vstack([sec, sec[:1]])
            out.append(("geofence", np.column_stack([closed, np.full(len(closed), around[2])])))
        for ob in self.obstacles:
            q, w = ob.terms()
            xy = EllipsoidSum(ob.center, q, w).project(np.eye(3)[:2]).outline_2d(samples)
            out.append((ob.name, np.column_stack([xy, np.full(len(xy), ob.center[2])])))
        return out


NO_STATICS = StaticConstraints()


# -- parsing -----------------------------------------------------------------------------------

def _mapping(value, where: str, known: tuple, required: tuple = ()) -> dict:
    if not isinstance(value, dict):
        raise InvalidInput(f"{where}: expected a mapping with keys {list(known)}, got {value!r}")
    check_keys(value, known, where)
    missing = [k for k in required if k not in value]
    if missing:
        raise InvalidInput(f"{where}: missing keys {missing} (expected {list(required)})")
    return value


def _box_faces(lo: np.ndarray, hi: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray, list]:
    if np.any(hi <= lo):
        raise InvalidInput(f"{where}: expected min < max on every axis, got min {lo.tolist()}, max {hi.tolist()}")
    normals = np.concatenate([np.eye(3), -np.eye(3)])
    return normals, np.concatenate([hi, -lo]), [f"fence {s}{a}" for s in "+-" for a in "xyz"]


def statics_from_dict(data, where: str = "static") -> StaticConstraints:
    """Parse the `static` mapping of a scenario or of the avoider's `static_file` (the keys are
    documented in docs/scenarios.md, "Static constraints"); errors name the key and what was
    expected. None or an empty mapping: no static constraint."""
    if data is None or data == {}:
        return NO_STATICS
    data = _mapping(data, where, ("geofence", "altitude", "obstacles", "clearance"))
    normals, offsets, names = [], [], []
    if data.get("geofence") is not None:
        n, g, nm = _geofence(data["geofence"], f"{where}.geofence")
        normals.append(n)
        offsets.append(g)
        names += list(nm)
    if data.get("altitude") is not None:
        for n, g, nm in _altitude(data["altitude"], f"{where}.altitude"):
            normals.append(n)
            offsets.append(g)
            names.append(nm)
    obstacles = _obstacles(data.get("obstacles") or [], f"{where}.obstacles")
    clearance = as_positive(data.get("clearance", 0.0), f"{where}.clearance", allow_zero=True)
    out = StaticConstraints(np.concatenate(normals) if normals else np.zeros((0, 3)),
                            np.concatenate(offsets) if offsets else np.zeros(0), tuple(names), tuple(obstacles),
                            clearance)
    if not out:
        raise InvalidInput(f"{where}: expected at least one of geofence, altitude or obstacles, got {sorted(data)}")
    return out


def _geofence(data, where: str):
    """The geofence's faces: (normals (F, 3) unit, offsets (F,) m, names) of normal'p <= offset."""
    fence = _mapping(data, where, ("box", "faces"))
    if ("box" in fence) == ("faces" in fence):
        raise InvalidInput(f"{where}: expected exactly one of 'box' or 'faces', got {sorted(fence)}")
    if "box" in fence:
        box = _mapping(fence["box"], f"{where}.box", ("min", "max"), ("min", "max"))
        return _box_faces(as_vector(box["min"], f"{where}.box.min", 3), as_vector(box["max"], f"{where}.box.max", 3),
                          f"{where}.box")
    faces = fence["faces"]
    if not isinstance(faces, list) or not faces:
        raise InvalidInput(f"{where}.faces: expected a non-empty list of "
                           f"{{normal: [x, y, z], offset: m}} (the half-space normal'p <= offset), got {faces!r}")
    n, g, nm = [], [], []
    for i, face in enumerate(faces):
        fw = f"{where}.faces[{i}]"
        face = _mapping(face, fw, ("normal", "offset", "name"), ("normal", "offset"))
        vec = as_vector(face["normal"], f"{fw}.normal", 3)
        size = float(np.linalg.norm(vec))
        if size < 1e-9:
            raise InvalidInput(f"{fw}.normal: expected a non-zero vector, got {vec.tolist()}")
        off = as_vector([face["offset"]], f"{fw}.offset", 1)[0]
        n.append(vec / size)
        g.append(off / size)
        nm.append(str(face.get("name", f"fence face {i}")))
    return np.array(n), np.array(g), nm


def _altitude(data, where: str) -> list:
    """The altitude limits as half-spaces: [(normal (1, 3), offset (1,) m, name)], floor first."""
    alt = _mapping(data, where, ("floor", "ceiling"))
    floor, ceiling = alt.get("floor"), alt.get("ceiling")
    if floor is None and ceiling is None:
        raise InvalidInput(f"{where}: expected 'floor' and/or 'ceiling' (m, world z up)")
    out = []
    if floor is not None:
        out.append((np.array([[0.0, 0.0, -1.0]]), -as_vector([floor], f"{where}.floor", 1), "altitude floor"))
    if ceiling is not None:
        out.append((np.array([[0.0, 0.0, 1.0]]), as_vector([ceiling], f"{where}.ceiling", 1), "altitude ceiling"))
    if floor is not None and ceiling is not None and float(ceiling) <= float(floor):
        raise InvalidInput(f"{where}: expected floor < ceiling, got floor {floor}, ceiling {ceiling}")
    return out


def _obstacles(raw, where: str) -> list:
    """The obstacles (boxes and ellipsoids, world frame), their ids unique."""
    if not isinstance(raw, list):
        raise InvalidInput(f"{where}: expected a list of {{id, box: ...}} or {{id, ellipsoid: ...}}, got {raw!r}")
    obstacles = [_obstacle(ob, f"{where}[{i}]", f"obstacle_{i + 1}") for i, ob in enumerate(raw)]
    if len({o.name for o in obstacles}) != len(obstacles):
        raise InvalidInput(f"{where}: ids must be unique, got {[o.name for o in obstacles]}")
    return obstacles


def _obstacle(ob, ow: str, default_id: str) -> "Obstacle":
    """One obstacle: a box (centre, half sizes m, yaw deg) or an ellipsoid (centre, semi-axes m)."""
    ob = _mapping(ob, ow, ("id", "box", "ellipsoid"))
    if ("box" in ob) == ("ellipsoid" in ob):
        raise InvalidInput(f"{ow}: expected exactly one of 'box' or 'ellipsoid', got {sorted(ob)}")
    name = str(ob.get("id", default_id))
    if "box" in ob:
        box = _mapping(ob["box"], f"{ow}.box", ("center", "half_size", "yaw_deg"), ("center", "half_size"))
        half = as_vector(box["half_size"], f"{ow}.box.half_size", 3)
        if np.any(half <= 0):
            raise InvalidInput(f"{ow}.box.half_size: expected three lengths > 0 (m), got {half.tolist()}")
        yaw = np.radians(as_vector([box.get("yaw_deg", 0.0)], f"{ow}.box.yaw_deg", 1)[0])
        return Obstacle(name, "box", as_vector(box["center"], f"{ow}.box.center", 3), _rz(yaw), half)
    ell = _mapping(ob["ellipsoid"], f"{ow}.ellipsoid", ("center", "semi_axes"), ("center", "semi_axes"))
    semi = as_vector(ell["semi_axes"], f"{ow}.ellipsoid.semi_axes", 3)
    if np.any(semi <= 0):
        raise InvalidInput(f"{ow}.ellipsoid.semi_axes: expected three lengths > 0 (m), got {semi.tolist()}")
    return Obstacle(name, "ellipsoid", as_vector(ell["center"], f"{ow}.ellipsoid.center", 3), shape=np.diag(semi ** 2))


def load_statics(path) -> StaticConstraints:
    """Static constraints from a YAML file (the avoider's `static_file`): either the `static`
    mapping itself or a mapping with a `static` key (a scenario file serves as is)."""
    import yaml

    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except FileNotFoundError as exc:
        raise InvalidInput(f"static file not found: {path}") from exc
    except OSError as exc:
        raise InvalidInput(f"static file {path}: cannot read it ({exc.strerror or exc})") from exc
    except yaml.YAMLError as exc:
        raise InvalidInput(f"static file {path}: not valid YAML ({exc})") from exc
    if isinstance(data, dict) and "static" in data:
        data = data["static"]
    if not data:
        raise InvalidInput(f"static file {path}: expected a mapping with some of geofence, altitude, obstacles, "
                           "clearance (or a `static` key holding one), got nothing")
    return statics_from_dict(data, f"{path}")


# -- the independent check -----------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class StaticReport:
    """times (S,) s; margins (S, K) m, per face (g - rho(n | R_p(t)) - clearance) and obstacle
    (the separation the direction search proves, minus clearance); names (K,); worst_margin,
    worst_time, worst_name: the minimum. `safe`: worst_margin >= -tolerance."""

    times: np.ndarray
    margins: np.ndarray
    names: tuple
    worst_margin: float
    worst_time: float
    worst_name: str
    tolerance: float

    @property
    def safe(self) -> bool:
        return self.worst_margin >= -self.tolerance


def verify_static(ego, statics: StaticConstraints, samples_per_step: int = 8, tolerance: float = 1e-6,
                  horizon_steps: int | None = None) -> StaticReport | None:
    """Check the ego's ReachTube `ego` (design frame) against `statics` (the same frame) at
    `samples_per_step` times per step of [0, horizon], independently of the program: the faces
    exactly on their normals (ReachTube.support), the obstacles with the verifier's direction
    search (core.verify). None when there is no static constraint."""
    from reach_ca.core.design.verify import verify_separation

    if not statics:
        return None
    dt = ego.controls.dt
    steps = ego.controls.steps if horizon_steps is None else int(horizon_steps)
    times = np.unique(np.round(np.concatenate([np.arange(0, steps + 1) * dt] + [
        np.arange(0, steps) * dt + ph for ph in np.arange(1, samples_per_step) * dt / samples_per_step]), 12))
    cols = []
    if statics.faces:
        rows = statics.normals @ ego.model.C                          # (K, n)
        cols.append(statics.offsets[None] - ego.support(rows, times) - statics.clearance)
    if statics.obstacles:
        rep = verify_separation(ego, list(statics.obstacles), statics.clearance, samples_per_step, tolerance,
                                horizon_steps)
        at = np.searchsorted(rep.times, times - 1e-9)
        cols.append(rep.margins[np.clip(at, 0, len(rep.times) - 1)])
    margins = np.concatenate(cols, axis=1)
    i, k = np.unravel_index(np.argmin(margins), margins.shape)
    return StaticReport(times, margins, statics.names, float(margins[i, k]), float(times[i]), statics.names[k],
                        tolerance)
