"""Telling a scenario file from a fleet file by its contents (no ROS needed: the demo command
asks before it imports the harness)."""

from __future__ import annotations

from reach_ca.core.base.errors import InvalidInput

__all__ = ["flight_file_kind"]


def flight_file_kind(path) -> str:
    """'fleet' for a fleet file (it has a `fleet` section), 'scenario' for a scenario file (an
    `ego` section), from the file's contents; InvalidInput saying what was found otherwise."""
    import yaml

    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except (OSError, yaml.YAMLError) as exc:
        raise InvalidInput(f"{path}: cannot read it as YAML ({type(exc).__name__}: {exc}); expected a scenario "
                           "file or a fleet file") from exc
    keys = set(data) if isinstance(data, dict) else set()
    if "fleet" in keys and "ego" not in keys:
        return "fleet"
    if "ego" in keys and "fleet" not in keys:
        return "scenario"
    found = f"top-level keys {sorted(keys)}" if isinstance(data, dict) else f"a {type(data).__name__}"
    raise InvalidInput(f"{path}: neither a scenario file (an `ego` section, config/scenarios/) nor a fleet file "
                       f"(a `fleet` section, config/fleets/), exactly one of them expected; found {found}")
