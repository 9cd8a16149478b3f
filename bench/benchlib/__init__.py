"""Shared helpers of the benchmarks in bench/ (not a benchmark itself: `make bench` runs only
bench/*.py, and this package lives one folder down).

Timing conventions (the machine has 2 shared cores and is noisy): every number is a median over
repeats, with the 90th percentile beside it; the variants compared are interleaved repeat by
repeat (in a shuffled order per repeat), so drifts in machine load hit all of them alike.
Speed targets are reported ('TARGET MET' / 'TARGET MISSED' lines), never asserted; correctness
checks raise `CheckFailed`, and `main_guard` turns that into a non-zero exit status.
"""

from __future__ import annotations

import contextlib
import os
import platform
import sys
import time
import traceback
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # run from a checkout without the editable install too
    sys.path.insert(0, str(ROOT))

import reach_ca  # noqa: E402,F401  (before numpy: reach_ca holds BLAS to one thread, as the nodes run)
import numpy as np  # noqa: E402

HEAD_ON = ROOT / "config" / "scenarios" / "head_on.yaml"


class CheckFailed(AssertionError):
    """A correctness check of a benchmark failed (the script exits non-zero)."""


def check(ok: bool, message: str) -> None:
    if not ok:
        raise CheckFailed(message)
    print(f"CHECK OK: {message}")


def main_guard(main) -> None:
    """Run main(); exit 1 on a failed correctness check or an error, 0 otherwise (missed speed
    targets included)."""
    try:
        main()
    except CheckFailed as exc:
        print(f"CHECK FAILED: {exc}", flush=True)
        sys.exit(1)
    except Exception:  # noqa: BLE001 - a crashed benchmark is a failed one
        traceback.print_exc()
        sys.exit(1)


def environment() -> str:
    import cvxpy
    import scipy

    parts = [f"python {platform.python_version()}", f"numpy {np.__version__}", f"scipy {scipy.__version__}",
             f"cvxpy {cvxpy.__version__}"]
    try:
        import clarabel
        parts.append(f"clarabel {clarabel.__version__}")
    except Exception:  # noqa: BLE001
        pass
    parts.append(f"cores {os.cpu_count()}")
    parts.append("load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    blas = {k: v for k, v in os.environ.items() if k.startswith("OPENBLAS")}
    parts.append(f"OPENBLAS env: {blas or 'unset'}")
    return ", ".join(parts)


def stats_ms(seconds) -> tuple[float, float]:
    """(median, p90) in ms of a list of durations in s."""
    arr = np.asarray(seconds, dtype=float) * 1e3
    return float(np.median(arr)), float(np.percentile(arr, 90))


def fmt(seconds) -> str:
    med, p90 = stats_ms(seconds)
    return f"median {med:8.2f} ms  p90 {p90:8.2f} ms  (n={len(seconds)})"


def target(ok: bool, text: str) -> None:
    print(f"{'TARGET MET' if ok else 'TARGET MISSED'}: {text}")


def timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


_BLAS_SETTERS: list | None = None


def _blas_setters() -> list:
    """ctypes setters of the thread count of the OpenBLAS builds numpy and scipy ship
    (numpy.libs / scipy.libs, scipy-openblas wheels); [] where none is found."""
    global _BLAS_SETTERS
    if _BLAS_SETTERS is None:
        import ctypes
        import glob

        import scipy

        _BLAS_SETTERS = []
        for pkg in (np, scipy):
            folder = Path(pkg.__file__).resolve().parent.parent / f"{pkg.__name__}.libs"
            for lib_path in sorted(glob.glob(str(folder / "libscipy_openblas*.so"))):
                try:
                    lib = ctypes.CDLL(lib_path)
                except OSError:
                    continue
                for sym in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads"):
                    if hasattr(lib, sym):
                        _BLAS_SETTERS.append(getattr(lib, sym))
                        break
    return _BLAS_SETTERS


def default_blas_threads() -> int:
    """OpenBLAS's own default: OPENBLAS_NUM_THREADS (or OMP_NUM_THREADS) if set, else the cores."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
        try:
            return max(1, int(os.environ[var]))
        except (KeyError, ValueError):
            continue
    return os.cpu_count() or 1


def set_blas_threads(count: int) -> bool:
    """Set the OpenBLAS thread count of numpy's and scipy's BLAS (False if not found)."""
    import ctypes

    setters = _blas_setters()
    for fn in setters:
        fn(ctypes.c_int(int(count)))
    return bool(setters)


def clear_geometry_cache() -> bool:
    """Empty the core's grid-geometry cache (for a 'cold' measurement); False if not found."""
    from reach_ca.core.tubes import geometry as reach

    done = False
    for name in ("_GEOMETRY_CACHE",):
        cache = getattr(reach, name, None)
        if isinstance(cache, dict):
            cache.clear()
            done = True
    for name in ("_cached_geometry",):
        fn = getattr(reach, name, None)
        if hasattr(fn, "cache_clear"):
            fn.cache_clear()
            done = True
    return done


class SolverClock:
    """Clarabel's own solve time inside the assembled programs: after `install()`, every
    `_SocClarabel` built wraps its solver so each `solve()` adds its wall time to `total` (s) and
    counts in `calls`; `reset()` zeroes both (e.g. before each timed update)."""

    def __init__(self):
        self.total, self.calls = 0.0, 0

    def reset(self) -> None:
        self.total, self.calls = 0.0, 0

    def install(self) -> "SolverClock":
        wrap_clarabel_solve(self._timed)
        return self

    @contextlib.contextmanager
    def _timed(self):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.total += time.perf_counter() - t0
            self.calls += 1


def wrap_clarabel_solve(around) -> None:
    """Every `_SocClarabel` built from now on runs each Clarabel `solve()` inside `around()`, a
    context manager (a timer); `update` passes through. The one place the benches reach into the
    assembled program's solver."""
    from reach_ca.core.design import program

    init = program._SocClarabel.__init__

    class Timed:
        def __init__(self, solver):
            self._solver = solver

        def update(self, **kw):
            return self._solver.update(**kw)

        def solve(self):
            with around():
                return self._solver.solve()

    def timed_init(obj, *args, **kwargs):
        init(obj, *args, **kwargs)
        obj.solver = Timed(obj.solver)

    program._SocClarabel.__init__ = timed_init


# -- scenario pieces ----------------------------------------------------------------------------

def load_head_on():
    from reach_ca import load_scenario

    return load_scenario(HEAD_ON)


def with_settings(settings, **changes):
    return replace(settings, **changes)


def perturbed_ego(ego, rng, position_mm: float = 3.0, velocity_mm_s: float = 1.0):
    """The ego initial set after a new odometry: centre shifted by a few mm (and mm/s)."""
    from reach_ca import Ellipsoid

    c = np.array(ego.center, dtype=float)
    c[0:3] += rng.normal(scale=position_mm * 1e-3, size=3)
    c[3:6] += rng.normal(scale=velocity_mm_s * 1e-3, size=3)
    return Ellipsoid(c, np.array(ego.shape))


def perturbed_track(track, rng, position_mm: float = 3.0, velocity_mm_s: float = 1.0):
    """A new report of the same track: centre shifted by a few mm (and mm/s)."""
    return replace(track,
                   position=np.asarray(track.position) + rng.normal(scale=position_mm * 1e-3, size=3),
                   velocity=np.asarray(track.velocity) + rng.normal(scale=velocity_mm_s * 1e-3, size=3))


def converging_tracks(base_track, count: int, meet=(0.0, 0.0, 0.0), cone_deg: float = 45.0):
    """`count` intruder tracks: the scenario's own first, then intruders that reach the point
    `meet` at the same time as it (t = 5 s for head_on), coming from directions on a cone of
    half-angle `cone_deg` about its approach direction, spread evenly around it. Each keeps the
    base track's speed, covariance and prediction model."""
    p0 = np.asarray(base_track.position, dtype=float)
    v0 = np.asarray(base_track.velocity, dtype=float)
    meet = np.asarray(meet, dtype=float)
    rel = p0 - meet
    dist, speed = float(np.linalg.norm(rel)), float(np.linalg.norm(v0))
    axis = rel / dist
    # An orthonormal pair perpendicular to the approach axis.
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    tracks = [base_track]
    cone = np.radians(cone_deg)
    for j in range(1, count):
        psi = 2 * np.pi * (j - 1) / max(count - 1, 1)
        u = np.cos(cone) * axis + np.sin(cone) * (np.cos(psi) * e1 + np.sin(psi) * e2)
        tracks.append(replace(base_track, track_id=f"{base_track.track_id}_c{j}",
                              position=meet + dist * u, velocity=-speed * u))
    return tracks
