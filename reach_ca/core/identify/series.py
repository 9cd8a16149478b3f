"""A flight log as streams, and the streams on one clock with what is usable marked.

Readers (reach_ca.logs) hand over `LogStreams`: each quantity with its own timestamps, in the
package's conventions (world ENU, body FLU, ZYX Euler angles roll, pitch, yaw in rad, thrust in N
or normalised to the vehicle's maximum). `align` resamples them onto a uniform grid and marks, per
sample, what real logs break:

- angle wrap-around: yaw (and roll, pitch near +-pi) is unwrapped per stream before interpolation,
  so a heading crossing +-180 deg interpolates through the short way;
- dropouts: a grid time farther than `max_gap` from the stream's samples on either side (linear
  quantities) or since the last sample (held setpoints) is not valid;
- estimator resets: a change of any reset counter (PX4's xy/z/vxy/vz and quaternion counters)
  ends a segment there, since the state jumps without the vehicle moving;
- position not valid (no GNSS fix) while velocity is: kept apart (`position_valid`), so velocity
  fits and checks still use those samples;
- ground: `airborne` from the log's land detector when it has one, else from height above the
  lowest part of the flight and speed; take-off and landing edges are trimmed.

`segments` returns the usable runs (airborne, valid, no reset inside) of at least a given length.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reach_ca.core.base.errors import InvalidInput

__all__ = ["LogRefused", "Stream", "LogStreams", "FlightSeries", "align", "segments", "REQUIRED"]

# What the attitude level needs from a log, and the acceleration level in addition or instead.
REQUIRED = {"attitude": ("attitude", "setpoint", "thrust", "local"),
            "acceleration": ("attitude", "accel_setpoint", "thrust", "local")}


class LogRefused(InvalidInput):
    """The log cannot support an identification or a check (a topic missing, never airborne, too
    short); the message says which and what was expected. Nothing is written then."""


@dataclass(frozen=True)
class Stream:
    """One quantity over time: t (N,) s increasing, values (N, k); `name` says what it came from
    (the log's topic and fields), for messages and the vehicle file's comments."""

    t: np.ndarray
    values: np.ndarray
    name: str = ""

    def __post_init__(self):
        t = np.asarray(self.t, dtype=float).reshape(-1)
        v = np.asarray(self.values, dtype=float)
        v = v.reshape(len(t), -1) if v.size else v.reshape(len(t), 0)
        keep = np.isfinite(t)
        t, v = t[keep], v[keep]
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        # Repeated timestamps (a logger writing one message twice): keep the last.
        last = np.append(np.diff(t) > 0, True)
        object.__setattr__(self, "t", t[last])
        object.__setattr__(self, "values", v[last])

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class LogStreams:
    """What a reader found in a log. Every stream optional; `align` says which are missing.

    attitude (N, 3): roll, pitch, yaw (rad, ZYX, body FLU to world ENU).
    setpoint (N, 3): the attitude setpoint, same convention (rad).
    thrust (N, 1): the collective thrust command, in `thrust_unit` ("N" or "normalised", 0..1 of
        the maximum).
    accel_setpoint (N, 3): world-frame acceleration setpoint (m/s^2, ENU).
    local (N, 8): position (3) m, velocity (3) m/s (world ENU), position valid, velocity valid (0/1).
    resets (N, 1): a counter that changes at every estimator reset (the readers sum the log's).
    landed (N, 1): the land detector (1 landed, 0 airborne).
    notes: what the reader chose (topic names, fields), in the order it chose them.
    """

    attitude: Stream | None = None
    setpoint: Stream | None = None
    thrust: Stream | None = None
    accel_setpoint: Stream | None = None
    local: Stream | None = None
    resets: Stream | None = None
    landed: Stream | None = None
    thrust_unit: str = "N"
    source: str = ""
    notes: tuple = ()

    def missing(self, level: str) -> list[str]:
        """The streams `level` needs that this log does not have (empty or absent)."""
        return [name for name in REQUIRED[level] if getattr(self, name) is None or len(getattr(self, name)) < 2]


@dataclass(frozen=True, eq=False)
class FlightSeries:
    """Streams on one uniform clock. t (N,) s, dt s; attitude, setpoint (N, 3) rad (unwrapped);
    thrust (N,) in thrust_unit; accel_setpoint (N, 3) m/s^2 or None; position, velocity (N, 3);
    valid (N,) every needed stream fresh; position_valid (N,); reset (N,) a reset happened
    between sample i-1 and i; airborne (N,); source and notes from the reader."""

    t: np.ndarray
    dt: float
    attitude: np.ndarray
    setpoint: np.ndarray
    thrust: np.ndarray
    accel_setpoint: np.ndarray | None
    position: np.ndarray
    velocity: np.ndarray
    valid: np.ndarray
    position_valid: np.ndarray
    reset: np.ndarray
    airborne: np.ndarray
    thrust_unit: str = "N"
    source: str = ""
    notes: tuple = field(default=())

    def __len__(self) -> int:
        return len(self.t)

    @property
    def usable(self) -> np.ndarray:
        return self.valid & self.airborne

    def slice(self, s: slice) -> "FlightSeries":
        """The samples in `s` (a segment), as a series of their own."""
        pick = {name: (None if getattr(self, name) is None else getattr(self, name)[s])
                for name in ("t", "attitude", "setpoint", "thrust", "accel_setpoint", "position", "velocity",
                             "valid", "position_valid", "reset", "airborne")}
        return FlightSeries(dt=self.dt, thrust_unit=self.thrust_unit, source=self.source, notes=self.notes, **pick)


def _linear(stream: Stream, t: np.ndarray, max_gap: float, angles: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of `stream` at t (values (N, k), fresh (N,)): fresh where the stream's
    samples on both sides are within max_gap of each other and t lies inside their span."""
    v = np.unwrap(stream.values, axis=0) if angles else stream.values
    out = np.column_stack([np.interp(t, stream.t, v[:, j]) for j in range(v.shape[1])])
    i = np.searchsorted(stream.t, t)
    inside = (i > 0) & (i < len(stream.t))
    ic = np.clip(i, 1, len(stream.t) - 1)
    gap = stream.t[ic] - stream.t[ic - 1]
    exact = np.isin(t, stream.t)
    return out, (inside & (gap <= max_gap)) | exact


def _held(stream: Stream, t: np.ndarray, max_gap: float, angles: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order hold (a setpoint holds until the next): the last sample at or before t, fresh
    while it is at most max_gap old."""
    v = np.unwrap(stream.values, axis=0) if angles else stream.values
    # 1 us of slack: a grid time computed as start + i / rate may land a rounding error before the
    # sample it coincides with, which would hold the previous setpoint for one more sample.
    i = np.searchsorted(stream.t, t + 1e-6, side="right") - 1
    ic = np.clip(i, 0, len(stream.t) - 1)
    return v[ic], (i >= 0) & (t - stream.t[ic] <= max_gap)


def _rate(streams: list[Stream]) -> float:
    """The grid rate (Hz): the median rate of the slowest needed stream, within 10 to 100 Hz."""
    rates = [1.0 / float(np.median(np.diff(s.t))) for s in streams if len(s) > 2 and np.median(np.diff(s.t)) > 0]
    if not rates:
        raise InvalidInput("log: the streams have no two distinct timestamps; expected a log with data over time")
    return float(np.clip(min(rates), 10.0, 100.0))


def align(logs: LogStreams, level: str = "attitude", rate: float | None = None, max_gap: float = 0.25,
          min_height: float = 0.5, edge: float = 1.0) -> FlightSeries:
    """The log on a uniform grid at `rate` Hz (default: the slowest needed stream's, 10 to
    100 Hz), over the span where the needed streams overlap. InvalidInput names the missing
    streams, or says the streams do not overlap. See the module docstring for the marks."""
    if level not in REQUIRED:
        raise InvalidInput(f"identify level: expected one of {tuple(REQUIRED)}, got {level!r}")
    missing = logs.missing(level)
    if missing:
        raise LogRefused(f"{logs.source or 'log'}: no {', '.join(missing)} data (needed for the {level} level); "
                           f"the reader found: {'; '.join(logs.notes) or 'nothing it knows'}")
    needed = [getattr(logs, name) for name in REQUIRED[level]]
    start, stop = max(s.t[0] for s in needed), min(s.t[-1] for s in needed)
    hz = rate or _rate(needed)
    if stop - start < 2.0 / hz:
        raise LogRefused(f"{logs.source or 'log'}: the streams {', '.join(REQUIRED[level])} do not overlap in time "
                           f"(expected one flight's topics)")
    t = start + np.arange(int(np.floor((stop - start) * hz)) + 1) / hz
    att, ok_att = _linear(logs.attitude, t, max_gap, angles=True)
    local, ok_loc = _linear(logs.local, t, max_gap)
    thrust, ok_thr = _held(logs.thrust, t, max_gap)
    valid = ok_att & ok_loc & ok_thr & (local[:, 7] > 0.5)
    setpoint = accel = None
    if logs.setpoint is not None and len(logs.setpoint) >= 2:
        setpoint, ok_sp = _held(logs.setpoint, t, max_gap, angles=True)
        valid &= ok_sp if level == "attitude" else True
    if logs.accel_setpoint is not None and len(logs.accel_setpoint) >= 2:
        accel, ok_acc = _held(logs.accel_setpoint, t, max_gap)
        valid &= ok_acc if level == "acceleration" else True
    if setpoint is None:
        setpoint = np.full((len(t), 3), np.nan)
    reset = _resets(logs.resets, t)
    position_valid = valid & (local[:, 6] > 0.5)
    airborne = _airborne(logs, t, local, position_valid, valid, min_height, edge, hz)
    return FlightSeries(t, 1.0 / hz, att, setpoint, thrust[:, 0], accel, local[:, 0:3], local[:, 3:6], valid,
                        position_valid, reset, airborne, logs.thrust_unit, logs.source, logs.notes)


def _resets(resets: Stream | None, t: np.ndarray) -> np.ndarray:
    """reset[i]: a reset counter changed in (t[i-1], t[i]]."""
    out = np.zeros(len(t), dtype=bool)
    if resets is None or len(resets) < 2:
        return out
    changed = resets.t[1:][np.any(np.diff(resets.values, axis=0) != 0, axis=1)]
    idx = np.searchsorted(t, changed, side="left")
    out[idx[(idx > 0) & (idx < len(t))]] = True
    return out


def _airborne(logs: LogStreams, t, local, position_valid, valid, min_height: float, edge: float,
              hz: float) -> np.ndarray:
    """In the air: the land detector's word when the log has one, else above `min_height` over
    the lowest 2 % of the valid heights, or moving faster than 1 m/s. Runs shorter than 1 s are
    dropped and `edge` seconds trimmed at both ends of each run (take-off, touch-down)."""
    if logs.landed is not None and len(logs.landed) >= 2:
        landed, fresh = _held(logs.landed, t, np.inf)
        air = fresh & (landed[:, 0] < 0.5)
    else:
        z = local[:, 2]
        ground = np.percentile(z[position_valid], 2) if position_valid.any() else np.inf
        air = (position_valid & (z - ground > min_height)) | (np.linalg.norm(local[:, 3:6], axis=1) > 1.0)
    air &= valid
    trim = int(round(edge * hz))
    out = np.zeros_like(air)
    for s in _runs(air):
        if (s.stop - s.start) / hz >= 1.0 + 2 * edge:
            out[s.start + trim:s.stop - trim] = True
    return out


def _runs(mask: np.ndarray) -> list[slice]:
    """The maximal runs of True in `mask` as slices."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(int))
    return [slice(int(a), int(b)) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))]


def segments(series: FlightSeries, min_duration: float = 2.0) -> list[slice]:
    """Runs of usable samples (airborne, valid) without a reset inside, at least `min_duration`
    seconds long, as slices of the series."""
    out = []
    for run in _runs(series.usable):
        cuts = [run.start] + [int(i) for i in np.flatnonzero(series.reset[run]) + run.start if i > run.start] + [run.stop]
        for a, b in zip(cuts[:-1], cuts[1:]):
            if (b - a) * series.dt >= min_duration:
                out.append(slice(a, b))
    return out
