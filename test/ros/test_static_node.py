"""The avoider's static_file parameter: the node reads a static-constraints file and names a bad one."""

from pathlib import Path

import pytest

from reach_ca.core.base.errors import InvalidInput
from reach_ca.interface import params

ROOT = Path(__file__).resolve().parents[2]


def test_the_node_reads_a_static_file_and_names_a_bad_one(tmp_path):
    values = {s.name: s.default for s in params.AVOIDER}
    values["static_file"] = str(ROOT / "config" / "static" / "example.yaml")
    cfg = params.avoider_config(values)
    assert cfg.statics.names == ("fence +x", "fence +y", "fence +z", "fence -x", "fence -y", "fence -z",
                                 "altitude floor", "altitude ceiling", "mast", "tree")
    assert cfg.statics.clearance == 0.5
    bad = tmp_path / "bad.yaml"
    bad.write_text("geofence: {box: {min: [0, 0, 0], max: [1, 1]}}\n")
    values["static_file"] = str(bad)
    with pytest.raises(InvalidInput, match=r"bad\.yaml\.geofence\.box\.max"):
        params.avoider_config(values)
    values["static_file"] = str(tmp_path / "missing.yaml")
    with pytest.raises(InvalidInput, match="not found"):
        params.avoider_config(values)
