"""`identify`: a vehicle's level model and its disturbance set from aligned flight series.

On the airborne segments of one or more logs: the inner loop (fit.fit_loop: roll and pitch from
their setpoints at the attitude level, the thrust acceleration per world axis from the
acceleration setpoint at the acceleration level), the thrust scale, thrust-direction gain, drag and
steady acceleration (fit.fit_translation), and the disturbance left over.

The disturbance W = E(bias, Q). The bias is the fit's steady acceleration c. Q bounds what is left
at `quantile`: the unexplained mean acceleration over every window of `bound_window` seconds
(velocity change minus the model's, divided by the window), a vector r per window; with sigma the
per-axis standard deviations of r, Q = diag((s sigma)^2) with s the `quantile` of the windows'
normalised length |r / sigma|, so that share of windows lies in W. The window is the scale at
which the tube feels w: the velocity error after t is the integral of w, and averaging over
shorter windows only adds sensor noise (a derivative) the velocity never shows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.identify.fit import LoopFit, TranslationFit, fit_loop, fit_translation, increments, thrust_direction
from reach_ca.core.identify.series import FlightSeries, LogRefused, segments

__all__ = ["LogRefused", "IdentifyOptions", "Identification", "identify", "residual_windows"]


@dataclass(frozen=True)
class IdentifyOptions:
    """level: "attitude" or "acceleration"; order: 1 or 2 (attitude inner loop); quantile in (0, 1]
    of the disturbance bound; bound_window (s); min_segment (s): shorter airborne runs are not
    used; min_airborne (s): less in total is refused; increment (s) of the thrust and drag fit's
    residual (and of its least-squares form); translation: "least-squares" on the increments (the
    default: exact in steady air) or "filter-error" (for gusty logs; fit.fit_translation)."""

    level: str = "attitude"
    order: int = 1
    quantile: float = 0.99
    bound_window: float = 1.0
    min_segment: float = 3.0
    min_airborne: float = 20.0
    increment: float = 0.2
    g: float = 9.81
    translation: str = "least-squares"


@dataclass(frozen=True, eq=False)
class Identification:
    """What identify found. loops: the inner-loop fits (roll, pitch, or x, y, z); translation;
    disturbance (world axes); residual (K, 3) m/s^2 the windows' unexplained mean acceleration
    (for figures); airborne_s and segments (count) used; sources: the logs and what was read."""

    options: IdentifyOptions
    loops: tuple
    translation: TranslationFit
    disturbance: Disturbance
    residual: np.ndarray
    airborne_s: float
    segments: int
    thrust_unit: str
    sources: tuple = field(default=())

    def loop(self, axis: str) -> LoopFit:
        return next(f for f in self.loops if f.axis == axis)


def _usable(series_list: list[FlightSeries], opts: IdentifyOptions) -> list[tuple[FlightSeries, list[slice]]]:
    """Each series with its usable segments; LogRefused when none is airborne long enough."""
    out, total, air = [], 0.0, 0.0
    for s in series_list:
        segs = segments(s, opts.min_segment)
        air += float(np.count_nonzero(s.airborne)) * s.dt
        total += sum(g.stop - g.start for g in segs) * s.dt
        if segs:
            out.append((s, segs))
    names = ", ".join(s.source or "log" for s in series_list)
    if air == 0.0:
        raise LogRefused(f"{names}: never airborne (no sample with the vehicle in the air and every needed stream "
                         "fresh); expected a log of a flight, not of a vehicle on the ground")
    if total < opts.min_airborne:
        raise LogRefused(f"{names}: too short: {total:.1f} s airborne in segments of at least {opts.min_segment:g} s "
                         f"without a dropout or an estimator reset ({air:.1f} s airborne in all); expected at least "
                         f"{opts.min_airborne:g} s")
    units = {s.thrust_unit for s in series_list}
    if len(units) > 1:
        raise LogRefused(f"{names}: thrust in different units across the logs ({sorted(units)}); expected logs of "
                         "one kind")
    return out


def residual_windows(usable, fit: TranslationFit, window: float, g: float) -> np.ndarray:
    """The unexplained mean acceleration (K, 3) m/s^2 over every window of `window` s in the segments."""
    out = []
    for series, segs in usable:
        h = max(int(round(window / series.dt)), 1)
        b = thrust_direction(series.attitude)
        for s in segs:
            if s.stop - s.start <= h:
                continue
            dv, integ = increments(series.velocity[s], np.hstack([series.thrust[s, None] * b[s], series.velocity[s]]),
                                   h, series.dt)
            hs = h * series.dt
            out.append((dv - fit.predicted_change(integ[:, 0:3], integ[:, 3:6], hs, g)) / hs)
    return np.vstack(out) if out else np.zeros((0, 3))


def _bound(residual: np.ndarray, bias, quantile: float) -> Disturbance:
    """W = E(bias, diag((s sigma)^2)) holding `quantile` of the residual windows (module docstring)."""
    r = residual - residual.mean(axis=0)
    sigma = np.maximum(r.std(axis=0), 1e-6)
    scale = float(np.quantile(np.linalg.norm(r / sigma, axis=1), quantile))
    return Disturbance.from_bound(scale * sigma, bias, quantile)


def _merge(usable, pick) -> list[tuple[np.ndarray, np.ndarray]]:
    return [pick(series, s) for series, segs in usable for s in segs]


def _acceleration_pieces(usable, fit: TranslationFit, axis: int, g: float):
    """(acceleration setpoint, achieved thrust acceleration) per segment on world axis `axis`."""
    gain = fit.thrust_scale * np.array([fit.direction_gain[0], fit.direction_gain[1], 1.0])
    out = []
    for series, segs in usable:
        if series.accel_setpoint is None:
            raise LogRefused(f"{series.source}: no acceleration setpoint (needed for the acceleration level)")
        a = gain * series.thrust[:, None] * thrust_direction(series.attitude) - np.array([0.0, 0.0, g])
        out += [(series.accel_setpoint[s, axis], a[s, axis]) for s in segs]
    return out


def identify(series_list: list[FlightSeries], opts: IdentifyOptions = IdentifyOptions()) -> Identification:
    """Fit the level model and the disturbance set on the usable parts of `series_list`."""
    if opts.level not in ("attitude", "acceleration"):
        raise InvalidInput(f"identify --level: expected attitude or acceleration, got {opts.level!r}")
    usable = _usable(series_list, opts)
    fits = []
    translation = _pooled_translation(usable, opts)
    if opts.level == "attitude":
        for j, axis in enumerate(("roll", "pitch")):
            fits.append(fit_loop(axis, opts.order, _merge(usable, lambda s, g, j=j: (s.setpoint[g, j],
                                                                                   s.attitude[g, j])),
                                 series_list[0].dt))
    else:
        for j, axis in enumerate(("x", "y", "z")):
            fits.append(fit_loop(axis, 1, _acceleration_pieces(usable, translation, j, opts.g), series_list[0].dt,
                                 tau0=0.1))
    residual = residual_windows(usable, translation, opts.bound_window, opts.g)
    if len(residual) < 10:
        raise LogRefused(f"too short: {len(residual)} windows of {opts.bound_window:g} s for the disturbance bound; "
                         "expected at least 10")
    return Identification(opts, tuple(fits), translation, _bound(residual, translation.bias, opts.quantile), residual,
                          sum(sum(g.stop - g.start for g in segs) * s.dt for s, segs in usable),
                          sum(len(segs) for _, segs in usable), series_list[0].thrust_unit,
                          tuple(f"{s.source}: {'; '.join(s.notes)}" for s in series_list))


def _pooled_translation(pieces, opts: IdentifyOptions) -> TranslationFit:
    """One thrust and drag fit over every log's segments (the logs share a clock rate: `align`
    of each at the same rate; the increments are pooled by stacking the logs)."""
    if len(pieces) == 1:
        series, segs = pieces[0]
        return fit_translation(series, segs, opts.g, opts.increment, opts.translation)
    dts = {round(s.dt, 9) for s, _ in pieces}
    if len(dts) > 1:
        raise InvalidInput(f"identify: the logs were aligned at different rates ({sorted(dts)} s); expected one rate")
    stacked = _concatenate([s.slice(g) for s, segs in pieces for g in segs])
    bounds = np.cumsum([0] + [g.stop - g.start for _, segs in pieces for g in segs])
    return fit_translation(stacked, [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])], opts.g,
                           opts.increment, opts.translation)


def _concatenate(parts: list[FlightSeries]) -> FlightSeries:
    """Segments of several logs end to end (their times are not used by the fits, only dt)."""
    first = parts[0]

    def cat(name):
        vals = [getattr(p, name) for p in parts]
        return None if any(v is None for v in vals) else np.concatenate(vals)
    return FlightSeries(cat("t"), first.dt, cat("attitude"), cat("setpoint"), cat("thrust"), cat("accel_setpoint"),
                        cat("position"), cat("velocity"), cat("valid"), cat("position_valid"), cat("reset"),
                        cat("airborne"), first.thrust_unit, first.source, first.notes)
