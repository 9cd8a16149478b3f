"""`reach-ca falsify`: search the encounter space for the avoider's failures (docs/campaign.md,
"Falsification").

    reach-ca falsify BASE --budget N --method cma|cem|random --out DIR [--seed S]
                     [--workers W | --scheduler tcp://HOST:PORT] [--population P] [--worst K]
                     [--compare DIR ...] [--estimate] [--time-limit SEC]
    reach-ca falsify --resume DIR [--workers W | --scheduler tcp://HOST:PORT]
    reach-ca falsify --reproduce FILE        (fly a written worst case again on the core loop)

Exit code: 0 no reported-safe loss of separation found; 1 one was found; 2 a bad option or a
--resume that does not match the stored search; 3 an evaluation raised or the cluster failed;
130 interrupted (the evaluations on disk stay: --resume continues the same search).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from reach_ca.commands.argtypes import count, nonnegative_float, positive_float, positive_int
from reach_ca.commands.campaign import _scheduler_address

HELP = "search the encounter space for losses of separation (CMA-ES, cross-entropy, random) on the campaign engine"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from reach_ca.campaign.falsify.methods import METHODS
    parser.add_argument("base", nargs="?", default=None, metavar="BASE",
                        help="base scenario (its campaign: and falsify: bounds sections narrow the space)")
    parser.add_argument("--budget", type=positive_int, default=None, metavar="N", help="evaluations (default 60)")
    parser.add_argument("--method", choices=METHODS, default=None, help="search method (default cma)")
    parser.add_argument("--seed", type=int, default=None, help="search seed (default 0)")
    parser.add_argument("--population", type=positive_int, default=None, metavar="P",
                        help="points per generation, evaluated in parallel (default 12)")
    parser.add_argument("--estimate", action="store_true",
                        help="with --method cem: importance-sampling estimates of P(loss while reported safe) and "
                             "P(loss), beside plain Monte Carlo on the same budget (flies 2 N)")
    parser.add_argument("--out", default=None, metavar="DIR", help="search directory (default out/falsify)")
    parser.add_argument("--resume", default=None, metavar="DIR", help="continue the search stored in DIR")
    parser.add_argument("--workers", type=count, default=None, metavar="W",
                        help="Dask LocalCluster worker processes (default 2; 0: serially in this process)")
    parser.add_argument("--scheduler", type=_scheduler_address, default=None, metavar="tcp://HOST:PORT",
                        help="fly on the existing Dask cluster of this scheduler")
    parser.add_argument("--worst", type=count, default=3, metavar="K",
                        help="worst encounters written as scenario files with figures (default 3)")
    parser.add_argument("--compare", nargs="+", default=(), metavar="DIR",
                        help="other search directories drawn beside this one in search.png (e.g. uniform sampling's)")
    parser.add_argument("--time-limit", type=nonnegative_float, default=0.0, metavar="SEC",
                        help="stop starting evaluations after SEC s (then --resume continues)")
    parser.add_argument("--rate", type=positive_float, default=None, metavar="HZ",
                        help="estimate and plan rate (default the campaign's, 4 Hz)")
    parser.add_argument("--tail", type=nonnegative_float, default=None, metavar="SEC",
                        help="nominal flight time after the latest closest time (default the campaign's)")
    parser.add_argument("--extra", type=nonnegative_float, default=None, metavar="SEC",
                        help="longest mitigated flight beyond the nominal one (default the campaign's)")
    parser.add_argument("--stop-at-loss", action="store_true",
                        help="end the search at its first reported-safe loss (once every point asked before it is flown; "
                             "the budget a bound)")
    parser.add_argument("--weaken", default=None, metavar="separation=F,prediction=G",
                        help="TEST OF THE SEARCH ONLY: fly a weakened avoider (its separation times F, the intruders' "
                             "accel_sigma in its tracks times G, each in (0, 1]); the objective keeps the scenario's "
                             "separation; no campaign rows are written")
    parser.add_argument("--reproduce", default=None, metavar="FILE",
                        help="fly a scenario file the search wrote again and compare with its recorded objective")


def _search(args):
    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.campaign.falsify.methods import MethodSettings
    from reach_ca.campaign.falsify.run import SearchSettings
    from reach_ca.campaign.falsify.store import FalsifyManifest
    from reach_ca.campaign.falsify.weaken import NONE, Weakening
    from reach_ca.campaign.settings import CampaignSettings

    if args.resume:
        m = FalsifyManifest.read(Path(args.resume))
        given = {"method": args.method, "budget": args.budget, "seed": args.seed,
                 "stop_at_loss": args.stop_at_loss or None}
        diff = [f"--{k.replace('_', '-')} {v} (stored {getattr(m, k)})" for k, v in given.items()
                if v is not None and v != getattr(m, k)]
        if diff or args.base or args.weaken or args.estimate and not m.estimate:
            raise InvalidInput(f"--resume {args.resume} continues the stored search; these differ or cannot be given: "
                               f"{', '.join(diff) or 'BASE / --weaken / --estimate'}")
        return SearchSettings(m.method, m.budget, m.seed, m.estimate, MethodSettings(**m.method_settings), m.settings,
                              Weakening(**m.weakening), m.stop_at_loss)
    if not args.base:
        raise InvalidInput("falsify: expected a BASE scenario (or --resume DIR, or --reproduce FILE)")
    changes = {k: getattr(args, k) for k in ("rate", "tail", "extra") if getattr(args, k) is not None}
    settings = replace(CampaignSettings(base=str(Path(args.base).resolve())), **changes)
    methods = MethodSettings(population=args.population or MethodSettings().population)
    return SearchSettings(args.method or "cma", args.budget or 60, args.seed or 0, args.estimate, methods, settings,
                          Weakening.parse(args.weaken) if args.weaken else NONE, args.stop_at_loss)


def _reproduce(path: str) -> int:
    import yaml
    from reach_ca.campaign.falsify.flight import replay_file
    recorded = yaml.safe_load(Path(path).read_text(encoding="utf-8"))["falsify"]["case"]
    got = replay_file(path)
    same = got["objective"] == recorded["objective"]
    print(f"{path}: objective {got['objective']:+.6f} m (recorded {recorded['objective']:+.6f} m), mitigated margin "
          f"{got['mitigated_margin']:+.6f} m, {'reported safe' if got['all_plans_safe'] else 'not reported safe'}: "
          f"{'reproduced' if same else 'DIFFERENT'}")
    return 0 if same else 1


def run(args) -> int:
    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.campaign.engine import EngineError
    from reach_ca.campaign.falsify.run import SearchStopped, falsify

    if args.reproduce:
        return _reproduce(args.reproduce)
    if args.scheduler is not None and args.workers is not None:
        raise InvalidInput("--workers sizes the embedded LocalCluster; with --scheduler that cluster's workers fly "
                           "(give one of the two)")
    search = _search(args)
    out = Path(args.resume or args.out or "out/falsify")
    try:
        summary = falsify(search, out, args.scheduler, 2 if args.workers is None else args.workers,
                          resume=bool(args.resume), worst=args.worst, compare=tuple(args.compare),
                          time_limit=args.time_limit)
    except SearchStopped as exc:
        print(str(exc), file=sys.stderr)
        return 130
    except EngineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    print(json.dumps({k: v for k, v in summary.items() if k != "worst"}, indent=2, default=float))
    for w in summary.get("worst", []):
        print(f"worst: {w['file']} objective {w['objective']:+.3f} m, reproduced from the file: {w['reproduced']}")
    print(f"wrote {out / 'summary.json'}, {out / 'search.png'}")
    if summary["errors"]:
        return 3
    return 1 if summary["reported_safe_losses"] else 0
