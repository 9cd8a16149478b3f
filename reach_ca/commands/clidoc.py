"""The flag reference of docs/cli.md, generated from the `reach-ca` argument parser itself.

Every subcommand's (and sub-subcommand's) arguments with their help texts, one table per command,
as one Markdown block between marker comments, so the page cannot drift from the parser
(test/test_cli.py compares them):

    python -m reach_ca.commands.clidoc --write docs/cli.md   rewrite the block in place
    python -m reach_ca.commands.clidoc --check docs/cli.md   exit 1, naming what differs
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["flag_reference", "parser_commands", "replaced", "BEGIN", "END"]

BEGIN = ("<!-- BEGIN generated flags (python -m reach_ca.commands.clidoc --write docs/cli.md; edit the "
         "commands' add_arguments, not this block) -->")
END = "<!-- END generated flags -->"


def _subparsers(parser: argparse.ArgumentParser) -> dict:
    """name -> parser of `parser`'s subcommands, in the order they were added."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def parser_commands(parser: argparse.ArgumentParser, prefix: str = "") -> list[tuple[str, argparse.ArgumentParser]]:
    """(command words, parser) of every subcommand under `parser`, depth first: 'design', ...,
    'campaign', 'campaign report'."""
    out = []
    for name, sub in _subparsers(parser).items():
        words = f"{prefix} {name}".strip()
        out.append((words, sub))
        out += parser_commands(sub, words)
    return out


def _metavar(action: argparse.Action) -> str:
    if action.metavar is not None:
        return " ".join(action.metavar) if isinstance(action.metavar, tuple) else str(action.metavar)
    if action.choices:
        return "{" + ",".join(map(str, action.choices)) + "}"
    return action.dest.upper() if action.option_strings else action.dest


def _option_row(action: argparse.Action) -> str:
    """One table row: the option's spellings with its value, and its help (%(default)s filled)."""
    value = "" if action.option_strings and action.nargs == 0 else " " + _metavar(action)
    names = ", ".join(f"`{o}{value}`" for o in action.option_strings) or f"`{_metavar(action)}`"
    text = " ".join((action.help or "").split())
    if "%(" in text:
        text = text % {**vars(action), "default": action.default}
    if action.option_strings and action.required:
        text = f"(required) {text}"
    return f"| {names} | {text.replace('|', chr(92) + '|')} |"


def _section(words: str, parser: argparse.ArgumentParser) -> list[str]:
    """The heading and the table of one command (its arguments in the order they were added)."""
    actions = [a for a in parser._actions if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))]
    lines = [f"### `reach-ca {words}`", ""]
    subs = _subparsers(parser)
    if subs:
        lines += [f"Subcommands: {', '.join(f'`{words} {name}`' for name in subs)}.", ""]
    if actions:
        lines += ["| argument | what |", "|---|---|", *(_option_row(a) for a in actions), ""]
    return lines


def flag_reference(parser: argparse.ArgumentParser | None = None) -> str:
    """The generated block (with its markers) for `parser` (default: reach-ca's)."""
    if parser is None:
        from reach_ca.commands.cli import build_parser
        parser = build_parser()
    lines = [BEGIN, ""]
    for words, sub in parser_commands(parser):
        lines += _section(words, sub)
    return "\n".join(lines + [END])


def replaced(text: str, block: str, where: str) -> str:
    """`text` with its generated-flags block (from the line starting with BEGIN's first words to
    END) replaced by `block`; SystemExit naming `where` when it has not exactly one."""
    opening = BEGIN.split(" (")[0]
    if text.count(opening) != 1 or text.count(END) != 1:
        raise SystemExit(f"{where}: expected one generated-flags block ({opening} ... {END}), "
                         f"found {text.count(opening)} openings and {text.count(END)} ends")
    head, rest = text.split(opening)
    return head + block + rest.split(END, 1)[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m reach_ca.commands.clidoc", description=__doc__.split("\n\n")[0])
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", metavar="FILE", help="rewrite the generated block of FILE in place")
    group.add_argument("--check", metavar="FILE", help="exit 1 when FILE's block differs from the parser")
    args = ap.parse_args(argv)
    path = Path(args.write or args.check)
    text = path.read_text(encoding="utf-8")
    new = replaced(text, flag_reference(), str(path))
    if args.write:
        path.write_text(new, encoding="utf-8")
        return 0
    if new != text:
        print(f"{path}: the generated flags differ from the reach-ca parser; run "
              f"python -m reach_ca.commands.clidoc --write {path}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
