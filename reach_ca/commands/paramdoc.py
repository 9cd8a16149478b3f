"""Print, write or check the node parameter tables generated from reach_ca/interface/param_specs.py.

The `ParamSpec` declarations in reach_ca/interface/param_specs.py are the one source of every node
parameter: name, default, range or choices, read-only flag and description. This module renders
them as the Markdown tables of docs/ros.md (between marker comments, one block per node) and
compares them with docs/ros.md and config/<node>.yaml, so neither can drift from the code
(test/test_paramdoc.py runs the comparison).

    reach-ca params --markdown            print the three tables (avoider, sim, mpc)
    reach-ca params --write docs/ros.md   rewrite the generated blocks of that file in place
    reach-ca params --check docs/ros.md   exit 1, naming what differs, when the file's blocks or
                                          config/*.yaml disagree with the code

The ParamSpecs are imported only when a command runs: they need rcl_interfaces (ROS), and the
rest of `reach-ca` does not.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["NODES", "HELP", "begin_marker", "end_marker", "markdown_table", "markdown_tables", "replace_blocks",
           "doc_mismatches", "config_mismatches", "add_arguments", "run"]

HELP = "print, write or check the node parameter tables (generated from reach_ca/interface/param_specs.py)"

# node name -> name of its ParamSpec tuple in reach_ca.interface.params
NODES = (("avoider", "AVOIDER"), ("sim", "SIM"), ("mpc", "MPC"))
REPO = Path(__file__).resolve().parents[2]


def begin_marker(node: str) -> str:
    return (f"<!-- BEGIN generated parameters: {node} (reach-ca params --write docs/ros.md; "
            "edit reach_ca/interface/param_specs.py, not this table) -->")


def end_marker(node: str) -> str:
    return f"<!-- END generated parameters: {node} -->"


def _specs() -> dict:
    """{node: (ParamSpec, ...)} and the names a scenario file owns."""
    from reach_ca.interface import params
    return {node: getattr(params, attr) for node, attr in NODES}, set(params.SCENARIO_OWNED)


def _cell(text: str) -> str:
    # A bare '|' (as in "|q|") would end the table cell.
    return str(text).replace("|", "\\|")


def _number(v) -> str:
    return f"{v:g}"


def _default(v) -> str:
    if isinstance(v, bool):
        return "`true`" if v else "`false`"
    if isinstance(v, str):
        return f"`{v}`" if v else "`''`"
    if isinstance(v, (list, tuple)):
        return "`[" + ", ".join(_number(x) for x in v) + "]`"
    return f"`{v!r}`" if isinstance(v, float) else f"`{v}`"


def _range(spec) -> str:
    if spec.choices:
        return " \\| ".join(spec.choices)
    if spec.low is not None and spec.high is not None:
        return f"[{_number(spec.low)}, {_number(spec.high)}]"
    if spec.low is not None:
        return f">= {_number(spec.low)}"
    if spec.high is not None:
        return f"<= {_number(spec.high)}"
    return ""


def markdown_table(specs, scenario_owned=frozenset()) -> str:
    """One Markdown table (header and one row per ParamSpec, in declaration order), no markers."""
    rows = ["| parameter | default | range / choices | ro | meaning |", "|---|---|---|---|---|"]
    for s in specs:
        name = f"`{s.name}`" + (" (scenario)" if s.name in scenario_owned else "")
        rows.append(f"| {name} | {_default(s.default)} | {_range(s)} | {'yes' if s.read_only else ''} | "
                    f"{_cell(s.description)} |")
    return "\n".join(rows)


def markdown_tables() -> dict:
    """{node: its table with the begin and end markers}, for every node of NODES."""
    specs, owned = _specs()
    return {node: f"{begin_marker(node)}\n{markdown_table(specs[node], owned)}\n{end_marker(node)}"
            for node, _ in NODES}


def _block(text: str, node: str) -> tuple[int, int] | None:
    """(start, end) character offsets of the node's generated block in `text`, markers included."""
    b, e = text.find(begin_marker(node)), text.find(end_marker(node))
    if b < 0 or e < b:
        return None
    return b, e + len(end_marker(node))


def replace_blocks(text: str) -> str:
    """`text` with every node's block replaced by the generated one; a missing block is an error."""
    for node, table in markdown_tables().items():
        span = _block(text, node)
        if span is None:
            raise ValueError(f"no block for {node!r}: expected the lines {begin_marker(node)!r} ... "
                             f"{end_marker(node)!r}")
        text = text[:span[0]] + table + text[span[1]:]
    return text


def doc_mismatches(path: Path) -> list[str]:
    """What differs between the generated blocks of the Markdown file `path` and the code."""
    text = Path(path).read_text(encoding="utf-8")
    problems = []
    for node, table in markdown_tables().items():
        span = _block(text, node)
        if span is None:
            problems.append(f"{path}: no generated block for {node}")
        elif text[span[0]:span[1]] != table:
            have = text[span[0]:span[1]].splitlines()
            want = table.splitlines()
            diff = [f"  file: {a}\n  code: {b}" for a, b in zip(have, want) if a != b]
            if len(have) != len(want):
                diff.append(f"  {len(have) - 2} lines in the file, {len(want) - 2} in the code")
            problems.append(f"{path}: the {node} table differs from reach_ca/interface/param_specs.py:\n" + "\n".join(diff))
    return problems


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


# Parameters a config file may leave out: the mpc's goal comes from the scenario (ego.goal) unless set.
OPTIONAL_IN_CONFIG = {"mpc": {"goal"}}


def config_mismatches(node: str, path: Path | None = None) -> list[str]:
    """What differs between config/<node>.yaml (or `path`) and the node's ParamSpecs: unknown
    or missing keys, values typed or valued unlike the code's defaults."""
    import yaml
    path = Path(path) if path is not None else REPO / "config" / f"{node}.yaml"
    specs = _specs()[0][node]
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    values = _flatten(((data or {}).get(node) or {}).get("ros__parameters") or {})
    names = {s.name for s in specs}
    problems = [f"{path}: unknown key {k!r}" for k in sorted(set(values) - names)]
    problems += [f"{path}: missing {k!r}" for k in sorted(names - set(values) - OPTIONAL_IN_CONFIG.get(node, set()))]
    for s in specs:
        if s.name not in values:
            continue
        v = values[s.name]
        if type(v) is not type(s.default):
            problems.append(f"{path}: {s.name} = {v!r} is not typed like the code's {s.default!r}")
        elif v != s.default:
            problems.append(f"{path}: {s.name} = {v!r}, the code's default is {s.default!r}")
    return problems


def add_arguments(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--markdown", action="store_true", help="print the tables with their markers (the default)")
    what.add_argument("--write", metavar="FILE", help="rewrite the generated blocks of FILE (e.g. docs/ros.md)")
    what.add_argument("--check", metavar="FILE", help="exit 1 when FILE's blocks or config/*.yaml disagree with "
                      "the code")


def run(args) -> int:
    try:
        if args.write:
            path = Path(args.write)
            try:
                path.write_text(replace_blocks(path.read_text(encoding="utf-8")), encoding="utf-8")
            except (OSError, ValueError) as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 2
            print(f"wrote {path} ({len(NODES)} tables)", file=sys.stderr)
            return 0
        if args.check:
            try:
                problems = doc_mismatches(Path(args.check))
            except OSError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 2
            problems += [p for node, _ in NODES for p in config_mismatches(node)]
            for p in problems:
                print(p)
            return 1 if problems else 0
        print("\n\n".join(markdown_tables().values()))
        return 0
    except ImportError as exc:
        print(f"error: the parameter declarations need ROS 2's rcl_interfaces ({exc})", file=sys.stderr)
        return 3
