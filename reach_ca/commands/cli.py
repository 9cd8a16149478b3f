"""`reach-ca`: offline design, verification and figures of scenario files (no ROS needed).

    reach-ca design SCENARIO [--json] [--plot FILE] [--nonlinear-samples N] [--samples-per-step S]
    reach-ca verify SCENARIO [--json] [--nonlinear-samples N] [--samples-per-step S]
    reach-ca plot   SCENARIO --out FILE [--nonlinear-samples N] [--samples-per-step S]

plus the optional commands registered in `PLUGINS` (see there). Exit codes, for scripts:

    0  safe: the independent verifier finds the designed tubes at least `separation` apart over
       all of [0, T] (`plot`: the figure was written)
    1  unsafe: no design meets the separation (the report says by how much)
    2  invalid input: a malformed scenario, a missing file, a bad option (one 'error: ...' line on
       stderr, no traceback)
    3  the command could not run: the solver failed, or an optional command's module did not import
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import textwrap

import numpy as np

from reach_ca.commands.argtypes import count, positive_int
from reach_ca.core.base.errors import InvalidInput, SolverFailure
from reach_ca.core.base.jsonable import jsonable

__all__ = ["main", "build_parser", "PLUGINS", "EXIT_SAFE", "EXIT_UNSAFE", "EXIT_INVALID", "EXIT_FAILURE",
           "format_design", "format_verification", "verification_dict"]

EXIT_SAFE, EXIT_UNSAFE, EXIT_INVALID, EXIT_FAILURE = 0, 1, 2, 3

# Optional subcommands, one module each. A module listed here is registered when it imports; it
# provides `add_arguments(parser)` (fill the subparser) and `run(args) -> int` (the exit code),
# and optionally `HELP` (one line; default: the first line of its docstring). To add a command,
# write the module and add a line here. A module that is absent is simply not offered; one that
# exists but fails to import (say, it needs rclpy) is offered as a command that explains why it
# cannot run and exits with 3, so the rest of the CLI keeps working.
PLUGINS: tuple[tuple[str, str], ...] = (
    ("demo", "reach_ca.commands.demo"),          # a scenario or a fleet file over DDS (make demo, make fleet-demo)
    ("campaign", "reach_ca.commands.campaign"),  # random encounters, nominal and mitigated (make campaign)
    ("falsify", "reach_ca.commands.falsify"),    # search for failures: CMA-ES, cross-entropy, random
    ("params", "reach_ca.commands.paramdoc"),    # the node parameter tables of docs/ros.md
    ("replay", "reach_ca.commands.replay"),      # a recorded flight (rosbag2) into a fresh avoider, compared
    ("fleet", "reach_ca.commands.fleet"),        # a cooperating fleet on the core loop (docs/fleet.md)
    ("fleet-demo", "reach_ca.commands.fleet_demo"),  # an alias of demo
    ("identify", "reach_ca.commands.identify"),  # a vehicle file from flight logs (docs/levels.md)
    ("model-check", "reach_ca.commands.model_check"),  # a vehicle file's tube against flight logs
)

from reach_ca.core.dynamics.levels import UNIT_OF_INPUT as INPUT_UNITS  # noqa: E402


# --------------------------------------------------------------------------- running a design

def _load(path: str):
    """The scenario at `path`; every way a file can be wrong becomes InvalidInput."""
    from reach_ca.core.scenarios.scenario import load_scenario
    try:
        return load_scenario(path)
    except InvalidInput:
        raise
    except OSError as exc:
        raise InvalidInput(f"{path}: cannot read the scenario ({exc.strerror or exc})") from exc
    except (TypeError, ValueError, KeyError, AttributeError, IndexError) as exc:
        # The core names the key for the errors it anticipates; anything else is still a
        # malformed file, not a crash of this program.
        raise InvalidInput(f"{path}: malformed scenario ({type(exc).__name__}: {exc})") from exc


def _design(args, nonlinear_samples: int):
    from reach_ca.core.scenarios.encounter import design
    scenario = _load(args.scenario)
    return design(scenario, nonlinear_samples=nonlinear_samples, samples_per_step=args.samples_per_step)


def _exit_code(report) -> int:
    return EXIT_SAFE if report.status == "safe" else EXIT_UNSAFE


def _write_figure(report, path: str):
    from reach_ca.figures.plot import design_figure
    try:
        return design_figure(report, path)
    except OSError as exc:
        raise InvalidInput(f"cannot write the figure {path}: {exc.strerror or exc}") from exc


# --------------------------------------------------------------------------- text output

def _mm(m: float) -> str:
    """A margin in the unit a reader wants: mm when small, m otherwise."""
    return f"{m * 1e3:+.1f} mm" if abs(m) < 0.1 else f"{m:+.3f} m"


def _header(command: str, report) -> list[str]:
    s = report.scenario
    lines = [f"reach-ca {command}: {s.name}  ({s.source})"]
    if s.description.strip():
        lines += textwrap.wrap(" ".join(s.description.split()), width=96, initial_indent="  ",
                               subsequent_indent="  ")
    return lines + [""]


def _status_line(report) -> str:
    s = report.scenario.settings
    horizon = s.dt * s.steps
    if report.status == "safe":
        return (f"status             SAFE: the designed ego tube stays >= {s.separation:g} m from every "
                f"intruder tube over [0, {horizon:g}] s, and its margin covers the model error")
    if report.status == "model_error":
        return f"status             MODEL ERROR (not safe): {report.status_reason}"
    if report.after.safe:
        return f"status             UNSAFE: {report.status_reason}"
    return (f"status             UNSAFE: the best design found comes closer than {s.separation:g} m to an "
            f"intruder tube within [0, {horizon:g}] s")


def _model_line(report) -> str:
    sc = report.scenario
    me = report.model_error
    if me is None:
        return "model error        not measured"
    inflated = (f"; the design kept {report.design_separation:g} m (separation + model error)"
                if report.design_separation is not None and report.design_separation > sc.settings.separation else "")
    line = f"model error        {me.describe()}, input level {sc.level}{inflated}"
    dist = report.to_dict()
    if "disturbance_width_m" in dist:
        how = "with the ancillary feedback" if dist["feedback"] else "open loop (feedback off)"
        line += (f"\ndisturbance        W adds {dist['disturbance_width_m']:.3f} m to the 5 s tube half-width {how} "
                 f"({dist['disturbance_width_open_loop_m']:.3f} m open loop); the feedback takes up to "
                 f"{dist['feedback_beta_max']:.2f} of the bound")
    return line


def format_verification(report) -> str:
    """The verification part of a report: status, worst margins before and after, per intruder."""
    a, b = report.after, report.before
    ids = [it.track_id for it in report.intruders]
    samples = _samples_per_step(a, report.scenario.settings.dt)
    lines = [
        _status_line(report),
        f"verified margin    {_mm(a.worst_margin)} at t = {a.worst_time:.2f} s vs {ids[a.worst_intruder]}"
        f"   (set distance - separation, 3-D)",
        f"margin before      {_mm(b.worst_margin)} at t = {b.worst_time:.2f} s vs {ids[b.worst_intruder]}"
        f"   (ego tube under the full bound Ubar: the undesigned encounter)",
        "",
        f"Verification: {samples} samples per step over [0, {a.times[-1]:g}] s, best separating direction "
        "at each, independent of the solver",
        f"  {'intruder':<16}{'before design':>26}{'after design':>28}",
    ]
    for j, name in enumerate(ids):
        ib, ia = int(np.argmin(b.margins[:, j])), int(np.argmin(a.margins[:, j]))
        lines.append(f"  {name:<16}{_mm(b.margins[ib, j]):>14} at t = {b.times[ib]:5.2f} s"
                     f"{_mm(a.margins[ia, j]):>16} at t = {a.times[ia]:5.2f} s")
    st = report.static
    if st is not None:
        lines += ["", f"Static constraints (clearance {report.scenario.statics.clearance:g} m): worst margin "
                  f"{_mm(st.worst_margin)} at t = {st.worst_time:.2f} s on {st.worst_name}"
                  f" ({'kept' if st.safe else 'LEFT'})"]
        for k, name in enumerate(st.names):
            i = int(np.argmin(st.margins[:, k]))
            lines.append(f"  {name:<28}{_mm(st.margins[i, k]):>14} at t = {st.times[i]:5.2f} s")
    return "\n".join(lines)


def _samples_per_step(sep, dt: float) -> int:
    """How many verifier samples fall in one step (times are k dt + j dt / S)."""
    t = np.asarray(sep.times)
    return max(int(np.count_nonzero(t < dt * (1.0 - 1e-9))), 1)


def _controls_table(report) -> list[str]:
    ctl = report.design.controls
    s = report.scenario
    names = list(s.model.input_names)
    units = [INPUT_UNITS.get(n, "") for n in names]
    semi = np.sqrt(np.diag(s.control_bound.shape))
    cbar = s.control_bound.center
    q = np.where(np.abs(ctl.centers - cbar) < 1e-9 * semi, cbar, ctl.centers)  # solver round-off
    cols = [f"{n} [{u}]" if u else n for n, u in zip(names, units)]
    lines = [
        "Designed control sets U_k = E(q_k, alpha_k Mbar), U_k held on [t_k-1, t_k); "
        "q_k = nominal control" + (", thrust measured from hover thrust m g" if names[0] in ("dF", "dT") else ""),
        "  " + f"{'k':>3}  {'t [s]':>11}  {'alpha_k':>8}  " + "  ".join(f"{c:>13}" for c in cols),
    ]
    for k in range(ctl.steps):
        t0, t1 = k * ctl.dt, (k + 1) * ctl.dt
        vals = "  ".join(f"{'0':>13}" if v == 0 else f"{v:>+13.4e}" for v in q[k])
        span = f"{t0:.2f}-{t1:.2f}"
        lines.append(f"  {k + 1:>3}  {span:>11}  {ctl.alpha[k]:>8.4f}  {vals}")
    bound = ", ".join(f"{n} {c:+.4g} +- {r:.4g} {u}".rstrip() for n, c, r, u in zip(names, cbar, semi, units))
    lines.append(f"  bound Ubar: {bound}")
    return lines


def format_design(report) -> str:
    """The human summary `reach-ca design` prints."""
    d, tm = report.design, report.timings
    ids = [it.track_id for it in report.intruders]
    nl = report.nonlinear
    nl_line = ("nonlinear check    not run (--nonlinear-samples 0)" if nl is None else
               f"nonlinear check    max excursion outside the linear tube {nl.max_excursion * 1e3:.2f} mm "
               f"({nl.positions.shape[0]} flights of the nonlinear vehicle in the designed sets)")
    lines = format_verification(report).split("\n")
    head, table = lines[:3], lines[3:]
    short = ("0 m (every constraint row met)" if d.shortfall <= 0 else
             f"{d.shortfall:.3f} m (the largest slack: the program could not meet every row)")
    lines = head + [
        _model_line(report),
        f"planned shortfall  {short}",
        f"binding            t = {d.binding[0]:.2f} s vs {ids[d.binding[1]]}   (smallest planned margin)",
        "alerts             " + "; ".join(
            f"{tid} {a.level}" + ("" if a.time_to_loss is None else f" (loss of separation at t = {a.time_to_loss:.2f} s"
                                  f" {'under the best design' if a.level == 'warning' else 'under Ubar'})")
            for tid, a in report.alerts.items()),
        nl_line,
        f"refinement         objective {d.objective_fixed:.4f} (directions from the nominal paths) -> "
        f"{d.objective:.4f} (refined), gain {d.refinement_gain:+.4f}, {d.solutions} solves"
        + (f" from {d.starts} direction starts (the nominal ones fell short)" if d.starts > 1 else ""),
        f"timings            solve {tm['solve']:.3f} s, refine {tm['refine']:.3f} s, verify {tm['verify']:.3f} s, "
        f"nonlinear {tm['nonlinear']:.3f} s, total {tm['total']:.3f} s",
    ] + table + [""] + _controls_table(report)
    return "\n".join(_header("design", report) + lines)


def verification_dict(report) -> dict:
    """The JSON form of `reach-ca verify --json`."""
    a, b = report.after, report.before
    ids = [it.track_id for it in report.intruders]
    per = []
    for j, name in enumerate(ids):
        ib, ia = int(np.argmin(b.margins[:, j])), int(np.argmin(a.margins[:, j]))
        per.append({"id": name, "margin_before_m": float(b.margins[ib, j]), "time_before_s": float(b.times[ib]),
                    "margin_after_m": float(a.margins[ia, j]), "time_after_s": float(a.times[ia])})
    return {
        "scenario": report.scenario.name,
        "status": report.status,
        "separation_m": report.scenario.settings.separation,
        "verified_margin_m": a.worst_margin,
        "worst_time_s": a.worst_time,
        "worst_intruder": ids[a.worst_intruder],
        "margin_before_m": b.worst_margin,
        "intruders": per,
        "nonlinear_max_excursion_m": None if report.nonlinear is None else report.nonlinear.max_excursion,
        "status_reason": report.status_reason,
        "model_error_m": None if report.model_error is None else report.model_error.value,
        "static_margin_m": None if report.static is None else report.static.worst_margin,
        "static_worst": None if report.static is None else report.static.worst_name,
    }




def _print_json(obj) -> None:
    print(json.dumps(jsonable(obj), indent=2, allow_nan=False))


# --------------------------------------------------------------------------- subcommands

def _cmd_design(args) -> int:
    report = _design(args, args.nonlinear_samples)
    if args.json:
        _print_json(report.to_dict())
    else:
        print(format_design(report))
    if args.plot:
        path = _write_figure(report, args.plot)
        print(f"wrote {path}", file=sys.stderr if args.json else sys.stdout)
    return _exit_code(report)


def _cmd_verify(args) -> int:
    report = _design(args, args.nonlinear_samples)
    if args.json:
        _print_json(verification_dict(report))
    else:
        lines = _header("verify", report) + [format_verification(report)]
        if report.nonlinear is not None:
            lines.append(f"  nonlinear check: max excursion outside the linear tube "
                         f"{report.nonlinear.max_excursion * 1e3:.2f} mm")
        print("\n".join(lines))
    return _exit_code(report)


def _cmd_plot(args) -> int:
    report = _design(args, args.nonlinear_samples)
    path = _write_figure(report, args.out)
    print(f"wrote {path}  ({report.scenario.name}: {report.status}, verified margin "
          f"{_mm(report.verified_margin)}, before design {_mm(report.margin_before)})")
    return EXIT_SAFE


def _common(p: argparse.ArgumentParser, nonlinear_default: int) -> None:
    p.add_argument("scenario", metavar="SCENARIO", help="scenario YAML file (see config/scenarios/)")
    p.add_argument("--nonlinear-samples", type=count, default=nonlinear_default, metavar="N",
                   help=f"nonlinear flights checked against the designed tube (0: skip; default {nonlinear_default})")
    p.add_argument("--samples-per-step", type=positive_int, default=8, metavar="S",
                   help="verifier samples per step of dt (default 8)")


def _add_design(p):
    _common(p, 16)
    p.add_argument("--json", action="store_true", help="print one JSON object (report.to_dict()) instead of text")
    p.add_argument("--plot", metavar="FILE", help="also write the design figure (PNG) to FILE")


def _add_verify(p):
    _common(p, 0)
    p.add_argument("--json", action="store_true", help="print the verification as one JSON object")


def _add_plot(p):
    _common(p, 16)
    p.add_argument("--out", required=True, metavar="FILE", help="the PNG to write")


BUILTINS = (
    ("design", _add_design, _cmd_design, "design the control sets of a scenario, verify them, print a summary"),
    ("verify", _add_verify, _cmd_verify, "design and print only the verification (margins before/after)"),
    ("plot", _add_plot, _cmd_plot, "design and write the figure (tubes, margin, control sets)"),
)


# --------------------------------------------------------------------------- plug-ins

def _register_plugin(sub, name: str, module_name: str) -> str | None:
    """Add the command `name` from `module_name`; returns why it is unavailable, or None."""
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            return None  # not written (yet): the command is not offered
        return _register_broken(sub, name, module_name, exc)
    except Exception as exc:  # noqa: BLE001 - a broken optional module must not break the CLI
        return _register_broken(sub, name, module_name, exc)
    add, run = getattr(module, "add_arguments", None), getattr(module, "run", None)
    if not (callable(add) and callable(run)):
        return _register_broken(sub, name, module_name,
                                TypeError("the module needs add_arguments(parser) and run(args) -> int"))
    doc = (module.__doc__ or "").strip().splitlines()
    help_text = getattr(module, "HELP", doc[0] if doc else name)
    p = sub.add_parser(name, help=help_text, description=module.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add(p)
    p.set_defaults(run=run)
    return None


def _register_broken(sub, name: str, module_name: str, exc: BaseException) -> str:
    """List the command (so --help shows it exists) and return the reason it cannot run."""
    sub.add_parser(name, help=f"(unavailable: {module_name} did not import)")
    return f"error: the {name!r} command is unavailable: {module_name} did not import ({type(exc).__name__}: {exc})"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser; `parser.unavailable` maps plug-in commands that failed to import to
    the message explaining why."""
    parser = argparse.ArgumentParser(
        prog="reach-ca", description=__doc__.split("\n\n")[0],
        epilog="exit codes: 0 safe, 1 unsafe, 2 invalid input, 3 solver failure or unavailable command")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, add, run, help_text in BUILTINS:
        p = sub.add_parser(name, help=help_text, description=help_text)
        add(p)
        p.set_defaults(run=run)
    parser.unavailable = {}
    for name, module_name in PLUGINS:
        reason = _register_plugin(sub, name, module_name)
        if reason:
            parser.unavailable[name] = reason
    return parser


def main(argv=None) -> int:
    """Entry point of the `reach-ca` console script; returns the exit code (never raises SystemExit)."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    if command in parser.unavailable:  # before parsing: its options are unknown to us
        print(parser.unavailable[command], file=sys.stderr)
        return EXIT_FAILURE
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2), already printed by argparse
        return exc.code if isinstance(exc.code, int) else EXIT_INVALID
    try:
        return int(args.run(args))
    except InvalidInput as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    except SolverFailure as exc:
        print(f"error: the solver failed: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
