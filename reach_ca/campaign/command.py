"""`reach-ca campaign`: its arguments and what each form runs."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..argtypes import positive_float, positive_int
from .report import format_summary
from .runner import campaign, replay, resummarise
from .settings import CampaignSettings


HELP = "Monte Carlo encounters, nominal vs mitigated, on the closed loop without ROS (make campaign)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `reach-ca campaign` options."""
    d = CampaignSettings()
    parser.add_argument("--encounters", type=positive_int, default=100, metavar="N",
                        help="number of encounters (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    parser.add_argument("--first", type=int, default=0, metavar="I",
                        help="index of the first encounter (default 0; e.g. to extend an earlier run of the "
                             "same seed, whose CSVs --from-csv then merges)")
    parser.add_argument("--workers", type=positive_int, default=2, metavar="W",
                        help="worker processes (default 2; 1 runs in this process)")
    parser.add_argument("--out", default="out/campaign", metavar="DIR", help="output directory (default out/campaign)")
    parser.add_argument("--rate", type=positive_float, default=d.rate, metavar="HZ",
                        help=f"estimate and plan rate (default {d.rate:g} Hz: one plan per tube step)")
    parser.add_argument("--refine-iterations", type=int, default=d.refine_iterations, metavar="R",
                        help=f"direction refinements per design (default {d.refine_iterations})")
    parser.add_argument("--verify-samples", type=positive_int, default=d.verify_samples, metavar="S",
                        help=f"tube-check samples per step (default {d.verify_samples})")
    parser.add_argument("--deadline", type=positive_float, default=d.deadline, metavar="SEC",
                        help=f"design wall-time budget (default {d.deadline:g} s)")
    parser.add_argument("--cpa-min", type=positive_float, default=d.cpa_min, metavar="SEC",
                        help=f"earliest nominal closest time (default {d.cpa_min:g} s)")
    parser.add_argument("--cpa-max", type=positive_float, default=d.cpa_max, metavar="SEC",
                        help=f"latest nominal closest time (default {d.cpa_max:g} s)")
    parser.add_argument("--base", default="", metavar="SCENARIO",
                        help="base scenario for everything not drawn (default config/scenarios/head_on.yaml)")
    parser.add_argument("--time-limit", type=float, default=0.0, metavar="SEC",
                        help="stop starting encounters after SEC s of wall time and report the finished "
                             "prefix 0..k-1 (default 0: no limit)")
    parser.add_argument("--from-csv", default=None, nargs="+", metavar="FILE",
                        help="fly nothing: rebuild summary.json and summary.png in --out from an encounters "
                             "CSV (e.g. the encounters.partial.csv of an interrupted run)")
    parser.add_argument("--replay", type=int, default=None, metavar="I",
                        help="fly only encounter I of --seed again and print its draw and every plan")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def run(args) -> int:
    """Run the campaign; exit code as in the package docstring."""
    from ..core.errors import InvalidInput
    if args.cpa_max < args.cpa_min:
        raise InvalidInput(f"--cpa-max ({args.cpa_max}) must be >= --cpa-min ({args.cpa_min})")
    if args.refine_iterations < 0:
        raise InvalidInput(f"--refine-iterations: expected an integer >= 0, got {args.refine_iterations}")
    settings = CampaignSettings(rate=args.rate, refine_iterations=args.refine_iterations,
                                verify_samples=args.verify_samples, deadline=args.deadline,
                                cpa_min=args.cpa_min, cpa_max=args.cpa_max, base=args.base)
    if args.replay is not None:
        return replay(args.seed, args.replay, settings)
    out = Path(args.out)
    if args.from_csv:
        summary = resummarise(args.from_csv, out, settings, args.workers)
        print(format_summary(summary))
        print(f"wrote {out / 'summary.json'}, {out / 'summary.png'}")
        return 1 if summary["reported_safe"]["violations"] else 0
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInput(f"--out {out}: cannot create it ({exc.strerror or exc})") from exc
    cmd = {k: v for k, v in vars(args).items() if k != "run"}
    rows, summary = campaign(args.encounters, args.seed, args.workers, out, settings,
                             progress=not args.quiet, args=cmd, time_limit=max(0.0, args.time_limit),
                             first=args.first)
    print(format_summary(summary))
    print(f"wrote {out / 'encounters.csv'}, {out / 'summary.json'}, {out / 'summary.png'}")
    if summary["errors"]:
        return 3
    return 1 if summary["reported_safe"]["violations"] else 0
