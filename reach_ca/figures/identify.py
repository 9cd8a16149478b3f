"""Figures of `reach-ca identify` (fits, residuals, window errors) and `reach-ca model-check`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from reach_ca.core.identify.fit import simulate_loop
from reach_ca.core.identify.series import segments

__all__ = ["identify_figure", "model_check_figure"]

_AXES = ("x", "y", "z")
_COLORS = ("tab:blue", "tab:orange", "tab:green")


def _loop_panel(ax, identified, series_list) -> None:
    """The first inner-loop axis: the logged response and the fit's, over the longest segment."""
    ident = identified.identification
    fit = ident.loops[0]
    series = series_list[0]
    seg = max(segments(series, ident.options.min_segment), key=lambda s: s.stop - s.start)
    seg = slice(seg.start, min(seg.stop, seg.start + int(20.0 / series.dt)))
    if ident.options.level == "attitude":
        ref, resp, unit = series.setpoint[seg, 0], series.attitude[seg, 0], "rad"
    else:
        tr = ident.translation
        from reach_ca.core.identify.fit import thrust_direction
        ref = series.accel_setpoint[seg, 0]
        resp = tr.thrust_scale * tr.direction_gain[0] * series.thrust[seg] * thrust_direction(series.attitude[seg])[:, 0]
        unit = "m/s^2"
    p = [np.log(fit.tau)] if fit.order == 1 else [np.log(fit.omega_n), np.log(fit.zeta)]
    sim = simulate_loop(fit.order, p, fit.gain, fit.offset, ref, resp, series.dt)
    t = series.t[seg] - series.t[seg][0]
    ax.plot(t, ref, color="0.6", lw=0.8, label="setpoint")
    ax.plot(t, resp, color="k", lw=1.0, label="logged")
    ax.plot(t[fit.order:], sim, color="tab:red", lw=1.0, ls="--", label=f"fit (tau {fit.tau:.3f} s, k {fit.gain:.3f})")
    ax.set(xlabel="t [s] (longest segment)", ylabel=f"{fit.axis} [{unit}]", title="inner loop: output-error fit")
    ax.legend(fontsize=7, loc="best")


def _residual_panel(ax, identified) -> None:
    """The level model's unexplained mean acceleration over the shortest windows, per world axis,
    with W's semi-axes about its centre."""
    res = identified.residuals[min(identified.residuals)]
    w = identified.vehicle.disturbance
    semi = np.sqrt(np.diag(w.shape))
    bins = np.linspace(-1.5 * semi.max(), 1.5 * semi.max(), 60)
    for j in range(3):
        ax.hist(res[:, j] - res[:, j].mean(), bins=bins, histtype="step", color=_COLORS[j], label=f"{_AXES[j]}")
        ax.axvline(semi[j], color=_COLORS[j], ls=":", lw=1)
        ax.axvline(-semi[j], color=_COLORS[j], ls=":", lw=1)
    ax.set(xlabel=f"unexplained mean acceleration over {min(identified.residuals):g} s [m/s^2] (W's semi-axes dotted)",
           ylabel="windows", title="residuals of the level model")
    ax.legend(fontsize=7)


def _window_panel(ax, identified) -> None:
    """The residuals' size per window length, normalised by W: at most 1 inside."""
    w = identified.vehicle.disturbance
    vals, vecs = np.linalg.eigh(w.shape)
    root_inv = (vecs / np.sqrt(np.maximum(vals, 1e-12))) @ vecs.T
    shift = w.center - identified.identification.translation.bias     # the residuals are about the fit's bias
    durations = sorted(identified.residuals)
    data = [np.linalg.norm((identified.residuals[d] - shift) @ root_inv, axis=1) for d in durations]
    ax.boxplot(data, tick_labels=[f"{d:g} s" for d in durations], whis=(1, 99), showfliers=False)
    ax.axhline(1.0, color="tab:red", ls="--", lw=1, label="W's boundary")
    ax.set(xlabel="window", ylabel="|W^-1/2 (r - centre)|", title="window errors (whiskers 1 and 99 %)")
    ax.legend(fontsize=7)


def _drag_panel(ax, identified, series_list) -> None:
    """Velocity change over the fit's increments: logged against the fit's, per world axis."""
    from reach_ca.core.identify.fit import increments, thrust_direction
    ident = identified.identification
    tr = ident.translation
    series = series_list[0]
    h = max(int(round(tr.h_s / series.dt)), 1)
    for seg in segments(series, ident.options.min_segment)[:3]:
        b = thrust_direction(series.attitude[seg])
        dv, integ = increments(series.velocity[seg], np.hstack([series.thrust[seg, None] * b, series.velocity[seg]]),
                               h, series.dt)
        pred = tr.predicted_change(integ[:, 0:3], integ[:, 3:6], h * series.dt, ident.options.g)
        for j in range(3):
            ax.plot(dv[::5, j], pred[::5, j], ".", ms=2, color=_COLORS[j])
    lim = ax.get_xlim()
    ax.plot(lim, lim, color="k", lw=0.8)
    ax.set(xlabel=f"logged velocity change over {tr.h_s:.2g} s [m/s]", ylabel="fit's [m/s]",
           title=f"thrust and drag: D = {', '.join(f'{d:.3f}' for d in tr.drag)} 1/s")


def identify_figure(identified, series_list, path) -> Path:
    """Four panels: the inner-loop fit, the thrust and drag fit, the residuals, the window errors."""
    fig = Figure(figsize=(12, 8.5), layout="constrained")
    ax = fig.subplots(2, 2)
    _loop_panel(ax[0, 0], identified, series_list)
    _drag_panel(ax[0, 1], identified, series_list)
    _residual_panel(ax[1, 0], identified)
    _window_panel(ax[1, 1], identified)
    fig.suptitle(f"reach-ca identify: {identified.vehicle.name} ({identified.vehicle.input_level} level)")
    out = Path(path)
    fig.savefig(out, dpi=110)
    return out


def model_check_figure(check, path, coverage: float) -> Path:
    """Three panels: each window's tube ratio over the log (<= 1 inside), the errors' distribution,
    and the coverage against the stated one."""
    fig = Figure(figsize=(12, 4.5), layout="constrained")
    ax = fig.subplots(1, 3)
    starts = np.array([w.start for w in check.windows])
    for name, label, color in (("ratio_v", "velocity", "tab:blue"), ("ratio_p", "position", "tab:orange")):
        vals = np.array([getattr(w, name) for w in check.windows], dtype=float)
        ax[0].plot(starts, vals, ".", ms=3, color=color, label=label)
    ax[0].axhline(1.0, color="tab:red", ls="--", lw=1)
    ax[0].set(xlabel="window start [s] (the log's clock)", ylabel="largest l'e / rho(l)", yscale="log",
              title=f"{len(check.windows)} windows of {check.horizon:g} s: inside at <= 1")
    ax[0].legend(fontsize=7)
    for name, label, color in (("v_error", "velocity [m/s]", "tab:blue"), ("p_error", "position [m]", "tab:orange")):
        vals = np.sort(np.array([getattr(w, name) for w in check.windows], dtype=float))
        vals = vals[np.isfinite(vals)]
        ax[1].plot(vals, np.arange(1, len(vals) + 1) / max(len(vals), 1), color=color, label=label)
    ax[1].set(xlabel="largest error over the window", ylabel="share of windows", title="open-loop errors")
    ax[1].legend(fontsize=7)
    ax[2].bar(["covered", "stated"], [check.coverage, coverage], color=["tab:green" if check.coverage >= coverage
                                                                       else "tab:red", "0.7"])
    ax[2].set(ylim=(0, 1.05), title=f"coverage {100 * check.coverage:.1f} %")
    out = Path(path)
    fig.savefig(out, dpi=110)
    return out
