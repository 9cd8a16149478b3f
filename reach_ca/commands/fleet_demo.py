"""`reach-ca fleet-demo FLEET_FILE ...`: an alias of `reach-ca demo FLEET_FILE ...` (the one demo
command takes a scenario file or a fleet file); it says so on stderr, then runs it."""

from __future__ import annotations

import sys

from reach_ca.commands import demo

HELP = "alias of `reach-ca demo` (a fleet file over DDS: sim + one avoider and one mpc process per vehicle)"
__all__ = ["add_arguments", "run", "HELP"]

add_arguments = demo.add_arguments


def run(args) -> int:
    print("reach-ca fleet-demo is an alias of `reach-ca demo`, which takes a fleet file too", file=sys.stderr)
    return demo.run(args)
