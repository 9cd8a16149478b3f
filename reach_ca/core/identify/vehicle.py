"""From an identification to a Vehicle the package flies, with where every value came from.

What a log identifies replaces the base vehicle's values; the rest (inertia, the simulated flight
controller's gains and limits) is the base's, and the comments say so. The mass: a log with the
thrust in N identifies the mass the thrust accelerates (1 / s); a log with normalised thrust
(PX4's) identifies only the maximum thrust per unit of mass (s), so the mass is the one given and
`max_thrust` = mass s (PX4 and MAVROS take thrust as a fraction of it, docs/levels.md).

The disturbance set is measured against the level model itself, not only against the fit: the
model is linear in the angles about a trim and first order in the loop, and what that costs
(cos of a tilt, the loop's shape) is unexplained acceleration the tube must carry as much as wind
is. So W's centre is the fit's steady acceleration plus the mean of what the level model leaves
over `bound_window`, and its shape holds `quantile` of what it leaves over windows of
bound_window, twice that, half the horizon and the horizon (the largest of the scales), each
window's velocity and position error turned into the constant disturbance that explains it
(windows.level_residuals).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.identify.identify import Identification, IdentifyOptions, identify
from reach_ca.core.identify.series import FlightSeries
from reach_ca.core.identify.windows import level_residuals

__all__ = ["IdentifiedVehicle", "identify_vehicle", "vehicle_to_dict"]


@dataclass(frozen=True, eq=False)
class IdentifiedVehicle:
    """vehicle: the result; identification: the fits; residuals {window s: (K, 3) m/s^2 world}:
    what the level model left (for W and the figure); provenance: key -> where the value came from."""

    vehicle: Vehicle
    identification: Identification
    residuals: dict
    provenance: dict


def _inner_loop(base: Vehicle, ident: Identification):
    loop = base.inner_loop
    fits = ident.loops
    if ident.options.level == "acceleration":
        return replace(loop, accel_tau=tuple(f.tau for f in fits))
    kappa = ident.translation.kappa
    gains = tuple(f.gain * kappa for f in fits)
    if ident.options.order == 2:
        return replace(loop, order=2, gain=gains, omega_n=tuple(f.omega_n for f in fits),
                       zeta=tuple(f.zeta for f in fits), tau=tuple(f.tau for f in fits))
    return replace(loop, order=1, tau=tuple(f.tau for f in fits), gain=gains)


def _mass(base: Vehicle, ident: Identification, mass: float | None) -> tuple[float, object]:
    """(mass kg, flight controller) from the thrust scale (module docstring)."""
    s = ident.translation.thrust_scale
    if ident.thrust_unit == "N":
        return 1.0 / s, base.controller
    m = float(mass if mass is not None else base.mass)
    fc = base.controller
    if fc.min_thrust >= m * s:
        raise InvalidInput(f"identify: the maximum thrust {m * s:.2f} N (mass {m:g} kg times {s:.3g} m/s^2 per unit "
                           f"of thrust) is below the base vehicle's min_thrust {fc.min_thrust:g} N; expected --mass")
    return m, replace(fc, max_thrust=m * s)


def _disturbance(ident: Identification, residuals: dict, bias) -> Disturbance:
    """W from the level model's residuals over the window lengths (module docstring)."""
    short = residuals[min(residuals)]
    if len(short) < 10:
        raise InvalidInput(f"identify: {len(short)} windows for the disturbance bound; expected at least 10")
    mean = short.mean(axis=0)
    sigma = np.maximum(short.std(axis=0), 1e-6)
    q = ident.options.quantile
    scale = max(float(np.quantile(np.linalg.norm((r - mean) / sigma, axis=1), q))
                for r in residuals.values() if len(r))
    return Disturbance.from_bound(scale * sigma, np.asarray(bias) + mean, q)


def identify_vehicle(series_list: list[FlightSeries], opts: IdentifyOptions, base: Vehicle, mass: float | None = None,
                     name: str = "identified", horizon: float = 5.0) -> IdentifiedVehicle:
    """Identify, build the vehicle, and measure its disturbance set against its level model."""
    ident = identify(series_list, opts)
    tr = ident.translation
    m, fc = _mass(base, ident, mass)
    drag = tuple(max(d, 0.0) for d in tr.drag)
    first = replace(base, name=name, mass=m, input_level=opts.level, drag=drag, inner_loop=_inner_loop(base, ident),
                    controller=fc, disturbance=Disturbance.from_bound(0.0, tr.bias, opts.quantile))
    durations = tuple(sorted({opts.bound_window, 2.0 * opts.bound_window, 0.5 * float(horizon), float(horizon)}))
    residuals = level_residuals(series_list, first, durations)
    vehicle = replace(first, disturbance=_disturbance(ident, residuals, tr.bias))
    return IdentifiedVehicle(vehicle, ident, residuals, _provenance(ident, drag, horizon, durations))


def _provenance(ident: Identification, drag, horizon: float, durations) -> dict:
    tr, o = ident.translation, ident.options
    where = f"{ident.airborne_s:.0f} s airborne in {ident.segments} segments"
    loops = ", ".join(f"{f.axis} rms {f.rms:.3g} ({100 * f.explained:.0f} % explained)" for f in ident.loops)
    out = {
        "mass": (f"the mass the logged thrust accelerates: 1 / thrust scale {tr.thrust_scale:.4g}"
                 if ident.thrust_unit == "N" else "given (--mass) or the base's: normalised thrust does not tell it"),
        "drag": (f"fitted on {where}: velocity increments over {tr.h_s:.2g} s against the thrust direction; "
                 f"rms {', '.join(f'{r:.3g}' for r in tr.rms)} m/s^2" +
                 ("; a negative fit set to 0" if any(d <= 0 for d in drag) else "")),
        "inner_loop": (f"order {o.order} output-error fit of the logged attitude to its setpoint on {where} ({loops}); "
                       f"gain = loop gain x thrust-direction gain {tr.kappa:.3f}; offsets "
                       f"{', '.join(f'{f.offset:+.3g}' for f in ident.loops)} rad not in the model"
                       if o.level == "attitude" else
                       f"accel_tau: first-order fit of the thrust acceleration to its setpoint on {where} ({loops})"),
        "disturbance": (f"bias: the fit's steady acceleration plus the level model's mean residual over "
                        f"{o.bound_window:g} s; "
                        f"bound: {o.quantile:g} of the level model's unexplained mean acceleration over windows of "
                        f"{', '.join(f'{d:g}' for d in durations)} s (the largest), flown from each window's start "
                        "on the logged inputs"),
        "inertia": "the base vehicle's (a log of setpoints does not tell it)",
        "flight_controller": ("the base vehicle's" if ident.thrust_unit == "N" else
                              "the base vehicle's but max_thrust: mass x the fitted thrust scale"),
    }
    return out


def vehicle_to_dict(v: Vehicle) -> dict:
    """The vehicle file form of `v` (Vehicle.from_dict reads it back)."""
    j = v.inertia
    loop, fc = v.inner_loop, v.controller
    inertia = [float(x) for x in np.diag(j)] if np.allclose(j, np.diag(np.diag(j))) else j.tolist()
    return {
        "name": v.name, "mass": float(v.mass), "inertia": inertia, "g": float(v.g), "input_level": v.input_level,
        "drag": [float(x) for x in v.drag],
        "inner_loop": {"order": int(loop.order), "tau": list(loop.tau), "gain": list(loop.gain),
                       "omega_n": list(loop.omega_n), "zeta": list(loop.zeta), "accel_tau": list(loop.accel_tau)},
        "flight_controller": {"attitude_p": list(fc.attitude_p), "rate_p": list(fc.rate_p),
                              "max_torque": list(fc.max_torque), "max_thrust": float(fc.max_thrust),
                              "min_thrust": float(fc.min_thrust), "thrust_tau": float(fc.thrust_tau),
                              "max_tilt_deg": float(np.degrees(fc.max_tilt))},
        "disturbance": v.disturbance.to_dict(),
    }
