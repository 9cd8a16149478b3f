"""A solver generated for one program's fixed structure (docs/math.md section 6, "The solver").

The assembled program (core.design.assembly) keeps one sparsity pattern per configuration (N,
rows per step, intruders, static rows, objective): every update changes numbers only. QOCO's
code generator `qocogen` writes, for exactly that pattern, a C solver running QOCO's interior
point method with its KKT factorisation unrolled over the known nonzeros (static memory, no
library); gcc compiles it into a shared library that this module calls through ctypes.

Reformulation. QOCO's Nesterov-Todd block of a second-order cone is dense, so the smoothness cone
(1 + (N-1) m rows) would put a dense block of that size into the generated factorisation. Before
generating, every cone longer than 1 + 2 CHUNK is split exactly into a two-level cone:
||v|| <= u  iff  there are w_c with ||v_c|| <= w_c for consecutive chunks v_c of v and
||w|| <= u. This adds one column and one row per chunk and leaves the optimum unchanged (the
extra columns are dropped from the returned x).

Cache. The library of a structure is built once, in a temporary directory, and moved into
`cache_root()/qocogen-<key>` (the key: a hash of the pattern, the cones, the generator's version
and the compiler), so every later designer of the same configuration, in this process or the
next, loads it in milliseconds. Building takes minutes (qocogen in Python, then gcc on a few MB of
generated C); `start_build` runs it in a background thread so the caller keeps solving with
Clarabel meanwhile.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from reach_ca.core.base.errors import InvalidInput

__all__ = ["CHUNK", "Structure", "GeneratedSolver", "cache_root", "compiler", "generator_available",
           "split_cones", "build", "start_build", "load", "Dispatch", "SOLVED"]

CHUNK = 3                 # rows per inner cone of a split cone (one step's change of z at m = 3)
GENERATOR_VERSION = "1"   # bump when the generated code or its wrapper changes: a new cache key
SOLVED = ("solved", "solved inaccurately")
_STATUS = ("unsolved", "solved", "solved inaccurately", "numerical problems", "maximum iterations reached")
_TOL = 1e-8               # QOCO's absolute and relative tolerances, set like Clarabel's defaults

# The wrapper compiled with the generated sources: one static workspace per library (the library
# is loaded once per program, and a program is solved by one thread at a time).
_SHIM = r"""
#include "qoco_custom.h"
static Workspace W;
void rc_init(double abstol, double reltol, int max_iters) {
    set_default_settings(&W); load_data(&W);
    W.settings.verbose = 0; W.settings.abstol = abstol; W.settings.reltol = reltol;
    W.settings.max_iters = max_iters;
}
int rc_solve(double* c, double* A, double* b, double* G, double* h, double* x, double* info) {
    update_c(&W, c); update_A(&W, A); update_b(&W, b); update_G(&W, G); update_h(&W, h);
    qoco_custom_solve(&W);
    for (int i = 0; i < W.n; ++i) x[i] = W.sol.x[i];
    info[0] = W.sol.obj; info[1] = W.sol.iters;
    return W.sol.status;
}
"""


# qocogen run in a child process on the arrays `build` saved (argv[1]: the work directory).
_GENERATE = """
import sys, numpy as np, scipy.sparse as sp, qocogen
d = np.load(sys.argv[1] + '/data.npz')
n, m, p, nonneg = (int(v) for v in d['dims'])
mat = lambda k, rows: sp.csc_matrix((d[k + '_data'], d[k + '_indices'], d[k + '_indptr']), shape=(rows, n))
qocogen.generate_solver(n, m, p, None, d['c'], mat('A', p), d['b'], mat('G', m), d['h'], nonneg, len(d['soc']),
                        d['soc'], output_dir=sys.argv[1], name='qoco_custom')
"""


def cache_root() -> Path:
    """Where generated solvers are kept: $REACH_CA_CACHE, else $XDG_CACHE_HOME/reach_ca, else
    ~/.cache/reach_ca."""
    if os.environ.get("REACH_CA_CACHE"):
        return Path(os.environ["REACH_CA_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "reach_ca"


def compiler() -> str | None:
    """The C compiler generated solvers are built with ($CC, else gcc, else cc), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def generator_available() -> str | None:
    """None when a generated solver can be built here; otherwise why not (one sentence)."""
    try:
        import qocogen  # noqa: F401
    except ImportError:
        return "qocogen is not installed (pip install -e '.[codegen]')"
    if compiler() is None:
        return "no C compiler found (gcc, cc or $CC)"
    return None


def _kind(cone) -> tuple[str, int]:
    text = str(cone)          # Clarabel's repr: 'ZeroConeT(120)'
    name, dim = text.split("(")
    return ("zero" if name.startswith("Zero") else "nonneg" if name.startswith("Nonneg") else "soc"), \
        int(dim.rstrip(")"))


@dataclass(frozen=True, eq=False)
class Structure:
    """What a generated solver is made for: the CSC pattern of A (rows, n), Clarabel's cones as
    (kind, dim) in order, and the split form's pattern (`split_cones`). key: the cache key."""

    A: sp.csc_matrix
    cones: tuple
    split: "_Split"
    key: str

    @classmethod
    def of(cls, A: sp.csc_matrix, cones) -> "Structure":
        kinds = tuple(_kind(c) for c in cones)
        if any(k not in ("zero", "nonneg", "soc") for k, _ in kinds):
            raise InvalidInput(f"generated solver: unsupported cones {kinds}")
        digest = hashlib.sha256()
        for part in (A.shape, A.indptr, A.indices, kinds, GENERATOR_VERSION, _qocogen_version(), compiler()):
            digest.update(repr(part).encode() if not isinstance(part, np.ndarray) else part.tobytes())
        pattern = sp.csc_matrix((np.ones(A.nnz), A.indices, A.indptr), shape=A.shape)
        return cls(pattern, kinds, split_cones(pattern, kinds, CHUNK), digest.hexdigest()[:24])


def _qocogen_version() -> str:
    try:
        from importlib.metadata import version
        return version("qocogen")
    except Exception:  # noqa: BLE001 - no qocogen: the key is only used where it is installed
        return "none"


@dataclass(frozen=True, eq=False)
class _Split:
    """The split form of A x + s = b: new pattern (rows2, n + extra), where each old entry of A.data
    goes (data_map), where each old row goes (row_map), the fixed -1 entries of the new rows
    (fixed), the new cones, and the zero-cone row count `zero`."""

    pattern: sp.csc_matrix
    data_map: np.ndarray
    fixed: np.ndarray
    row_map: np.ndarray
    cones: tuple
    extra: int
    zero: int

    def values(self, adata: np.ndarray) -> np.ndarray:
        out = np.empty(self.pattern.nnz)
        out[self.data_map] = adata
        out[self.fixed] = -1.0
        return out

    def rhs(self, b: np.ndarray) -> np.ndarray:
        out = np.zeros(self.pattern.shape[0])
        out[self.row_map] = b
        return out


def split_cones(A: sp.csc_matrix, cones, chunk: int) -> _Split:
    """Split every second-order cone longer than 1 + 2 chunk into an outer cone (u, w_1..w_C) and
    inner cones (w_c, v_c), v_c `chunk` consecutive rows of v (see the module docstring). The new
    rows read s = w_c: an entry -1 in w_c's column and right-hand side 0."""
    order, out_cones, start, extra = [], [], 0, 0     # order: (old row) or (-1 - new column)
    for kind, dim in cones:
        if kind == "soc" and dim - 1 > 2 * chunk:
            count = -(-(dim - 1) // chunk)
            ws = list(range(extra, extra + count))
            extra += count
            out_cones.append(("soc", 1 + count))
            order += [start] + [-1 - w for w in ws]
            for c, w in enumerate(ws):
                lo, hi = 1 + c * chunk, min(1 + (c + 1) * chunk, dim)
                out_cones.append(("soc", 1 + hi - lo))
                order += [-1 - w] + list(range(start + lo, start + hi))
        else:
            out_cones.append((kind, dim))
            order += list(range(start, start + dim))
        start += dim
    order = np.asarray(order)
    n = A.shape[1]
    row_map = np.full(A.shape[0], -1)
    old = order >= 0
    row_map[order[old]] = np.nonzero(old)[0]
    new_rows = np.nonzero(~old)[0]
    new_cols = n + (-1 - order[~old])
    number = sp.csc_matrix((np.arange(1.0, A.nnz + 1), A.indices, A.indptr), shape=A.shape).tocoo()
    tags = np.r_[number.data, -np.ones(new_rows.size)]
    M = sp.csc_matrix((tags, (np.r_[row_map[number.row], new_rows], np.r_[number.col, new_cols])),
                      shape=(order.size, n + extra))
    M.sort_indices()
    data_map = np.empty(A.nnz, dtype=int)
    kept = M.data > 0
    data_map[(M.data[kept] - 1).astype(int)] = np.nonzero(kept)[0]
    pattern = sp.csc_matrix((np.ones(M.nnz), M.indices, M.indptr), shape=M.shape)
    zero = sum(d for k, d in out_cones if k == "zero")
    return _Split(pattern, data_map, np.nonzero(~kept)[0], row_map, tuple(out_cones), extra, zero)


class GeneratedSolver:
    """The compiled solver of one Structure, loaded from `path` (a shared library)."""

    def __init__(self, structure: Structure, path: Path):
        self.structure, self.path = structure, Path(path)
        self._lib = ctypes.CDLL(str(self.path))
        dbl = ctypes.POINTER(ctypes.c_double)
        self._lib.rc_solve.argtypes = [dbl] * 7
        self._lib.rc_solve.restype = ctypes.c_int
        self._lib.rc_init.argtypes = [ctypes.c_double, ctypes.c_double, ctypes.c_int]
        self._lib.rc_init(_TOL, _TOL, 200)
        sp_ = structure.split
        full = sp_.pattern
        number = sp.csc_matrix((np.arange(1.0, full.nnz + 1), full.indices, full.indptr), shape=full.shape)
        self._eq = number[:sp_.zero].tocsc().data.astype(int) - 1      # A's entries in QOCO's A (equalities)
        self._cone = number[sp_.zero:].tocsc().data.astype(int) - 1    # and in QOCO's G (conic rows)
        self._x = np.zeros(full.shape[1])
        self._info = np.zeros(2)

    def solve(self, q: np.ndarray, adata: np.ndarray, b: np.ndarray) -> tuple[str, np.ndarray, float, int]:
        """(status, x (n,) in the program's layout, objective q'x, iterations) for Clarabel's data."""
        sp_ = self.structure.split
        vals, rhs = sp_.values(adata), sp_.rhs(b)
        arrays = [np.ascontiguousarray(a, dtype=float) for a in
                  (np.r_[q, np.zeros(sp_.extra)], vals[self._eq], rhs[:sp_.zero], vals[self._cone], rhs[sp_.zero:])]
        ptr = [a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for a in arrays + [self._x, self._info]]
        code = self._lib.rc_solve(*ptr)
        status = _STATUS[code] if 0 <= code < len(_STATUS) else f"status {code}"
        n = self.structure.A.shape[1]
        return status, self._x[:n].copy(), float(self._info[0]), int(self._info[1])


def _cached(structure: Structure) -> Path:
    return cache_root() / f"qocogen-{structure.key}" / "libqoco_custom.so"


def load(structure: Structure) -> GeneratedSolver | None:
    """The cached solver of `structure`, or None when it has not been built."""
    path = _cached(structure)
    return GeneratedSolver(structure, path) if path.exists() else None


def build(structure: Structure, q: np.ndarray, adata: np.ndarray, b: np.ndarray) -> GeneratedSolver:
    """Generate and compile the solver of `structure` (numbers q, adata, b: any instance, they seed
    the generated code's default data only) into the cache, and load it. Minutes."""
    reason = generator_available()
    if reason:
        raise InvalidInput(f"generated solver: {reason}")
    target = _cached(structure)
    target.parent.parent.mkdir(parents=True, exist_ok=True)
    sp_ = structure.split
    full = sp.csc_matrix((sp_.values(adata), sp_.pattern.indices, sp_.pattern.indptr), shape=sp_.pattern.shape)
    rhs = sp_.rhs(b)
    soc = [d for k, d in sp_.cones if k == "soc"]
    nonneg = sum(d for k, d in sp_.cones if k == "nonneg")
    with tempfile.TemporaryDirectory(dir=target.parent.parent) as work:
        eq, cone = full[:sp_.zero].tocsc(), full[sp_.zero:].tocsc()
        np.savez(Path(work) / "data.npz", c=np.r_[q, np.zeros(sp_.extra)], b=rhs[:sp_.zero], h=rhs[sp_.zero:],
                 soc=np.array(soc), dims=np.array([full.shape[1], full.shape[0] - sp_.zero, sp_.zero, nonneg]),
                 **{f"{k}_{part}": getattr(m, part) for k, m in (("A", eq), ("G", cone))
                    for part in ("data", "indices", "indptr")})
        # In a child process: qocogen prints as it goes (a redirect here would silence every other
        # thread of this process for minutes) and holds large tables while it generates.
        done = subprocess.run([sys.executable, "-c", _GENERATE, work], capture_output=True, text=True)
        if done.returncode != 0:
            raise InvalidInput(f"generated solver: qocogen failed: {done.stderr[-2000:]}")
        src = Path(work) / "qoco_custom"
        (src / "rc_shim.c").write_text(_SHIM)
        _compile(src)
        final = Path(work) / "final"
        final.mkdir()
        shutil.move(str(src / "libqoco_custom.so"), final / "libqoco_custom.so")
        try:
            os.replace(final, target.parent)       # atomic: a concurrent build of the same key loses
        except OSError:
            if not target.exists():
                raise
    return GeneratedSolver(structure, target)


def _compile(src: Path) -> None:
    # -O1: the unrolled factorisation is one function of some MB; -O2 and up take many times
    # longer to compile it for no measurable speed (see docs/benchmarks.md).
    sources = ["qoco_custom.c", "cone.c", "utils.c", "ldl.c", "kkt.c", "rc_shim.c"]
    cmd = [compiler(), "-O1", "-fPIC", "-shared", "-o", "libqoco_custom.so", *sources, "-lm"]
    done = subprocess.run(cmd, cwd=src, capture_output=True, text=True)
    if done.returncode != 0:
        raise InvalidInput(f"generated solver: {' '.join(cmd)} failed: {done.stderr[-2000:]}")


class _Build:
    """A background build: `result` the solver once done, `error` why it failed."""

    def __init__(self, structure, q, adata, b):
        self.result: GeneratedSolver | None = None
        self.error: str | None = None
        self.thread = threading.Thread(target=self._run, args=(structure, q.copy(), adata.copy(), b.copy()),
                                       daemon=True, name=f"qocogen-{structure.key[:8]}")
        self.thread.start()

    def _run(self, *args):
        try:
            self.result = build(*args)
        except Exception as exc:  # noqa: BLE001 - the caller reports it and stays on Clarabel
            self.error = f"{type(exc).__name__}: {exc}"


_BUILDS: dict[str, _Build] = {}
_LOCK = threading.Lock()


def start_build(structure: Structure, q, adata, b) -> _Build:
    """The build of `structure` under way in this process (started now if it is not)."""
    with _LOCK:
        if structure.key not in _BUILDS:
            _BUILDS[structure.key] = _Build(structure, q, adata, b)
        return _BUILDS[structure.key]


_LOG = logging.getLogger("reach_ca.solver")
_SAID: set = set()


def _say_once(text: str) -> None:
    """Log `text` once per process (a fleet of designers falls back for one reason, said once)."""
    if text not in _SAID:
        _SAID.add(text)
        _LOG.warning(text)


class Dispatch:
    """Which solver solves one assembled program (`solver`: program.SOLVERS).

    'clarabel': Clarabel always. 'generated': the structure's generated solver when it is built;
    until then (its build runs in the background from the first solve on, or is loaded from the
    cache at once) and where it cannot be built (no qocogen, no compiler: said once in the log)
    Clarabel solves, and every instance the generated solver does not end 'solved' is solved again
    by Clarabel. `name` is the solver of the last solve, `fallback` why Clarabel solved a program
    that asked for the generated solver ('' when it did not), `fallbacks` how many instances the
    generated solver handed back. `wait`: build in the foreground at the first solve (benchmarks)."""

    def __init__(self, solver: str, A: sp.csc_matrix, cones, wait: bool = False):
        self.requested, self.wait = solver, wait
        self.name, self.fallback, self.fallbacks = "clarabel", "", 0
        self._solver: GeneratedSolver | None = None
        self._build: _Build | None = None
        self.structure: Structure | None = None
        if solver != "generated":
            return
        why = generator_available()
        if why:
            self.fallback = f"generated solver unavailable ({why}): solving with Clarabel"
            _say_once(self.fallback)
            return
        self.structure = Structure.of(A, cones)
        self._solver = load(self.structure)
        if self._solver is None:
            self.fallback = "generated solver being built: solving with Clarabel meanwhile"

    def ready(self, q, adata, b) -> GeneratedSolver | None:
        """The generated solver if it can solve now (starts or finishes its build)."""
        if self._solver is not None or self.structure is None:
            return self._solver
        if self._build is None:
            if self.wait:
                self._solver = build(self.structure, q, adata, b)
                self.fallback = ""
                return self._solver
            self._build = start_build(self.structure, q, adata, b)
        if self._build.result is not None:
            self._solver, self.fallback = self._build.result, ""
        elif self._build.error is not None:
            self.fallback = f"generated solver build failed ({self._build.error}): solving with Clarabel"
            _say_once(self.fallback)
            self.structure = None
        return self._solver

    def handed_back(self, status: str) -> None:
        """The generated solver ended `status` on an instance: Clarabel solves it (counted, said once)."""
        self.fallbacks += 1
        _say_once(f"generated solver ended {status!r} on an instance: Clarabel solved it (and will any other)")

    def values(self) -> dict:
        """For /diagnostics: the solver asked for, the one that solved last, and the fallback."""
        return {"solver requested": self.requested, "solver": self.name,
                "solver fallback": self.fallback, "solver fallback solves": self.fallbacks}
