"""`reach-ca campaign`: its arguments and what each form runs (docs/campaign.md)."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from reach_ca.commands.argtypes import count, nonnegative_float, positive_float, positive_int
from reach_ca.campaign.engine import EngineError
from reach_ca.campaign.progress import MODES
from reach_ca.campaign.report import format_summary
from reach_ca.campaign.runner import CampaignStopped, campaign, replay, report, resummarise
from reach_ca.campaign.settings import CampaignSettings


HELP = "Monte Carlo encounters, nominal vs mitigated, on the closed loop without ROS (make campaign)"

# Options that define the campaign (stored in DIR/campaign.json): their default is None here so
# that --resume can tell an option given on the command line from one left out (then the stored
# value is used). The documented defaults are these.
_DEFAULTS = {"encounters": 100, "seed": 0, "first": 0}
_SETTING_OPTIONS = ("rate", "refine_iterations", "verify_samples", "deadline", "cpa_min", "cpa_max", "tail",
                    "extra", "base", "shadow_alerts", "objective", "fly_to_goal")


def _scheduler_address(text: str) -> str:
    if not re.fullmatch(r"([a-z]+://)?[^\s/:]+:\d{1,5}", text):
        raise argparse.ArgumentTypeError(f"expected a Dask scheduler address tcp://HOST:PORT (as `dask scheduler` "
                                         f"prints it), got {text!r}")
    return text


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `reach-ca campaign` options, and its `report` subcommand."""
    _add_campaign_arguments(parser)
    _add_settings_arguments(parser, CampaignSettings())
    _add_mode_arguments(parser)
    _add_report(parser)


def _add_campaign_arguments(parser: argparse.ArgumentParser) -> None:
    """Which encounters, on which engine, into which directory."""
    parser.add_argument("--encounters", type=positive_int, default=None, metavar="N",
                        help="number of encounters (default 100)")
    parser.add_argument("--seed", type=int, default=None, help="campaign seed (default 0)")
    parser.add_argument("--first", type=count, default=None, metavar="I",
                        help="index of the first encounter (default 0; a shard or an extension of the same "
                             "seed, which `campaign report` then merges)")
    parser.add_argument("--workers", type=count, default=None, metavar="W",
                        help="Dask LocalCluster worker processes (default 2; 0 flies in this process, serially)")
    parser.add_argument("--scheduler", type=_scheduler_address, default=None, metavar="tcp://HOST:PORT",
                        help="fly on the existing Dask cluster of this scheduler instead of a LocalCluster")
    parser.add_argument("--dashboard-address", default=":8787", metavar="[HOST]:PORT",
                        help="the LocalCluster's dashboard (default :8787; served only when bokeh is installed)")
    parser.add_argument("--out", default=None, metavar="DIR", help="campaign directory (default out/campaign)")
    parser.add_argument("--resume", default=None, metavar="DIR",
                        help="continue the campaign in DIR: its stored seed and settings, the encounters not yet "
                             "in DIR/encounters.csv")
    parser.add_argument("--overwrite", action="store_true",
                        help="start again in an --out that already holds a campaign (deletes its rows)")


def _add_settings_arguments(parser: argparse.ArgumentParser, d: CampaignSettings) -> None:
    """The flight settings (CampaignSettings; `d` gives the defaults the help names)."""
    parser.add_argument("--rate", type=positive_float, default=None, metavar="HZ",
                        help=f"estimate and plan rate (default {d.rate:g} Hz: one plan per tube step)")
    parser.add_argument("--refine-iterations", type=count, default=None, metavar="R",
                        help=f"direction refinements per design (default {d.refine_iterations})")
    parser.add_argument("--verify-samples", type=positive_int, default=None, metavar="S",
                        help=f"tube-check samples per step (default {d.verify_samples})")
    parser.add_argument("--deadline", type=positive_float, default=None, metavar="SEC",
                        help="design wall-time budget (default none: designs are budgeted in solves, "
                             f"at most {d.max_solves}, so no row depends on the machine's load)")
    parser.add_argument("--cpa-min", type=positive_float, default=None, metavar="SEC",
                        help=f"earliest nominal closest time (default {d.cpa_min:g} s)")
    parser.add_argument("--cpa-max", type=positive_float, default=None, metavar="SEC",
                        help=f"latest nominal closest time (default {d.cpa_max:g} s)")
    parser.add_argument("--tail", type=nonnegative_float, default=None, metavar="SEC",
                        help=f"nominal flight time after --cpa-max (default {d.tail:g} s)")
    parser.add_argument("--extra", type=nonnegative_float, default=None, metavar="SEC",
                        help=f"longest mitigated flight beyond the nominal one (default {d.extra:g} s)")
    parser.add_argument("--base", default=None, metavar="SCENARIO",
                        help="base scenario for everything not drawn, and with a campaign: section the distribution "
                             "(default config/scenarios/realistic_head_on.yaml; the paper's: "
                             "config/scenarios/head_on.yaml)")
    parser.add_argument("--objective", choices=("size", "progress", "lexicographic", "baseline"), default=None,
                        help="the program's objective for every encounter: 'size' (the paper's), 'progress' (the "
                             "sets kept near the goal-directed input) or 'lexicographic' (the largest sets, then the "
                             "smallest deviation), docs/math.md section 17; default: the base scenario's design: "
                             "objective. 'baseline' flies the constant-velocity DAIDALUS-like baseline (a turn to "
                             "the right at the first predicted loss of well-clear) instead of the avoider")
    parser.add_argument("--fly-to-goal", action="store_const", const=True, default=None,
                        help="fly every mitigated flight on to the goal after the encounter is over, so the cost_* "
                             "columns (goal times, path lengths, deviation) are measured (default: end it when the "
                             "encounter is over; the classification is the same, the cost columns blank)")
    parser.add_argument("--shadow-alerts", action="store_const", const=True, default=None,
                        help="also run the avoider on every nominal flight without flying its tubes, and report "
                             "how far ahead of the nominal losses of separation its alerts came (nominal_* columns; "
                             "about half again the time per encounter)")


def _add_mode_arguments(parser: argparse.ArgumentParser) -> None:
    """What to do instead of (or while) flying: a time limit, a summary from CSVs, one replay, the progress."""
    parser.add_argument("--time-limit", type=float, default=0.0, metavar="SEC",
                        help="stop starting encounters after SEC s of wall time and report the finished "
                             "prefix first..k-1 (default 0: no limit)")
    parser.add_argument("--from-csv", default=None, nargs="+", metavar="FILE",
                        help="fly nothing: rebuild summary.json and summary.png in --out from encounters CSVs")
    parser.add_argument("--replay", type=int, default=None, metavar="I",
                        help="fly only encounter I of --seed again and print its draw and every plan")
    parser.add_argument("--progress", choices=MODES, default="auto",
                        help="auto (default): a bar when stderr is a terminal, else a line every "
                             "--progress-every rows; bar; lines; none")
    parser.add_argument("--progress-every", type=positive_int, default=100, metavar="N",
                        help="rows between two progress lines (default 100)")
    parser.add_argument("--quiet", action="store_true", help="no progress (= --progress none)")


def _add_report(parser: argparse.ArgumentParser) -> None:
    """The `campaign report DIR [DIR ...]` subcommand."""
    sub = parser.add_subparsers(dest="campaign_command", metavar="{report}", required=False)
    rp = sub.add_parser("report", help="one summary over several campaign directories (shards, resumed runs)",
                        description="Merge the rows of campaign directories into one summary.json and "
                                    "summary.png, with the campaign's exact bounds. Identical duplicate "
                                    "encounters count once; differing ones are an error.")
    rp.add_argument("directories", nargs="+", metavar="DIR", help="campaign directories (each with campaign.json)")
    rp.add_argument("--out", default=None, metavar="DIR",
                    help="where the summary goes (default: the directory, when there is one; required otherwise)")
    rp.set_defaults(run=run_report)


def _settings(args, stored: CampaignSettings | None) -> CampaignSettings:
    from reach_ca.core.base.errors import InvalidInput
    base = stored or CampaignSettings()
    given = {k: getattr(args, k) for k in _SETTING_OPTIONS if getattr(args, k) is not None}
    if given.get("base"):
        given["base"] = str(Path(given["base"]).resolve())     # the same file from any working directory
    values = {k: given.get(k, getattr(base, k)) for k in _SETTING_OPTIONS}
    if values["cpa_max"] < values["cpa_min"]:
        raise InvalidInput(f"--cpa-max ({values['cpa_max']}) must be >= --cpa-min ({values['cpa_min']})")
    return CampaignSettings(**{**vars(base), **values}) if stored else CampaignSettings(**values)


def run(args) -> int:
    """Run the campaign; exit code as in the package docstring."""
    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.campaign.store import read_manifest
    stored = None
    if args.resume is not None:
        if args.out is not None and Path(args.out).resolve() != Path(args.resume).resolve():
            raise InvalidInput(f"--resume {args.resume} continues that directory; --out {args.out} names another "
                               f"(give one of them)")
        if args.from_csv or args.replay is not None:
            raise InvalidInput("--resume flies the rest of a campaign; it does not combine with --from-csv or --replay")
        stored = read_manifest(Path(args.resume))
    if args.scheduler is not None and args.workers is not None:
        raise InvalidInput(f"--workers {args.workers} sizes the embedded LocalCluster; with --scheduler the workers "
                           f"of that cluster fly the encounters (give one of the two)")
    settings = _settings(args, stored.settings if stored else None)
    ident = {k: getattr(args, k) if getattr(args, k) is not None else
             (getattr(stored, k) if stored else _DEFAULTS[k]) for k in _DEFAULTS}
    workers = 2 if args.workers is None else args.workers
    if args.replay is not None:
        return replay(ident["seed"], args.replay, settings)
    out = Path(args.resume or args.out or "out/campaign")
    if args.from_csv:
        summary = resummarise(args.from_csv, out, settings, max(workers, 1))
        print(format_summary(summary))
        for text in summary["notes"]:
            print(f"note: {text}", file=sys.stderr)
        print(f"wrote {out / 'summary.json'}, {out / 'summary.png'}")
        return 1 if summary["reported_safe"]["violations"] else 0
    cmd = {k: v for k, v in vars(args).items() if k != "run"}
    try:
        rows, summary = campaign(ident["encounters"], ident["seed"], workers, out, settings,
                                 progress="none" if args.quiet else args.progress, args=cmd,
                                 time_limit=max(0.0, args.time_limit), first=ident["first"],
                                 scheduler=args.scheduler, resume=stored is not None, overwrite=args.overwrite,
                                 progress_every=args.progress_every, dashboard_address=args.dashboard_address)
    except (EngineError, CampaignStopped) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    print(format_summary(summary))
    print(f"wrote {out / 'encounters.csv'}, {out / 'summary.json'}, {out / 'summary.png'}")
    if summary["errors"]:
        return 3
    return 1 if summary["reported_safe"]["violations"] else 0


def run_report(args) -> int:
    """`reach-ca campaign report DIR [DIR ...] [--out DIR]`: exit 0, 1 when a reported-safe
    encounter lost separation, 3 when an encounter raised (as the campaign itself)."""
    out = Path(args.out) if args.out else None
    summary = report([Path(d) for d in args.directories], out)
    where = out or Path(args.directories[0])
    print(format_summary(summary))
    print(f"merged            {len(args.directories)} directories, {summary['encounters']} encounters "
          f"({summary['duplicates_dropped']} identical duplicates counted once), {summary['missing']} requested "
          f"encounters missing")
    for text in summary["notes"]:
        print(f"note: {text}", file=sys.stderr)
    print(f"wrote {where / 'summary.json'}, {where / 'summary.png'}")
    if summary["errors"]:
        return 3
    return 1 if summary["reported_safe"]["violations"] else 0
