"""One source per parameter: the ParamSpec declarations of reach_ca/interface/params.py.

docs/ros.md's parameter tables are generated from them (reach_ca/commands/paramdoc.py, `reach-ca params
--write docs/ros.md`) and config/<node>.yaml repeats their defaults; these tests fail, naming
what differs, when the file, the YAML or the code has drifted. The comparisons are also checked
to notice a drift at all (a changed description, default, range or read-only flag).
"""

from dataclasses import replace
from pathlib import Path

import pytest

from reach_ca.commands import cli
from reach_ca.commands import paramdoc
from reach_ca.interface import params

ROOT = Path(__file__).resolve().parents[2]
ROS_MD = ROOT / "docs" / "ros.md"


def test_docs_ros_md_tables_are_the_generated_ones():
    assert paramdoc.doc_mismatches(ROS_MD) == [], "run: reach-ca params --write docs/ros.md"


@pytest.mark.parametrize("node", [n for n, _ in paramdoc.NODES])
def test_config_yaml_repeats_the_declared_defaults(node):
    assert paramdoc.config_mismatches(node) == []


@pytest.mark.parametrize("change", [
    dict(description="a description that drifted"),
    dict(default=123.0),
    dict(low=-1.0),
    dict(read_only=True),
])
def test_a_drifted_declaration_is_noticed_in_the_doc(monkeypatch, change):
    spec = next(s for s in params.AVOIDER if s.name == "max_sigma_angle")
    assert all(getattr(spec, k) != v for k, v in change.items()), "the change must change something"
    drifted = tuple(replace(s, **change) if s is spec else s for s in params.AVOIDER)
    monkeypatch.setattr(params, "AVOIDER", drifted)
    problems = paramdoc.doc_mismatches(ROS_MD)
    assert len(problems) == 1 and "avoider" in problems[0] and "max_sigma_angle" in problems[0], problems


def test_a_drifted_yaml_value_and_a_missing_key_are_noticed(tmp_path):
    text = (ROOT / "config" / "avoider.yaml").read_text()
    assert "    odom_timeout: 0.5 " in text and "    deadline: 0.2 " in text
    bad = tmp_path / "avoider.yaml"
    bad.write_text(text.replace("    odom_timeout: 0.5 ", "    odom_timeout: 0.7 ")
                   .replace("    deadline: 0.2 ", "    # deadline removed "))
    problems = paramdoc.config_mismatches("avoider", bad)
    assert any("odom_timeout" in p and "0.7" in p for p in problems), problems
    assert any("missing 'deadline'" in p for p in problems), problems
    assert len(problems) == 2, problems


def test_every_declared_parameter_has_one_row_and_a_bar_does_not_split_a_cell():
    tables = paramdoc.markdown_tables()
    for node, attr in paramdoc.NODES:
        specs = getattr(params, attr)
        rows = [r for r in tables[node].splitlines() if r.startswith("| `")]
        assert [r.split("`")[1] for r in rows] == [s.name for s in specs]
        # 5 cells = 6 unescaped bars ('|q|' in quat_tolerance's description is escaped)
        assert all(r.replace("\\|", "").count("|") == 6 for r in rows), node


def test_write_then_check_round_trips_through_the_cli(tmp_path, capsys):
    doc = tmp_path / "ros.md"
    doc.write_text("intro\n\n" + "\n\n".join(f"{paramdoc.begin_marker(n)}\nold\n{paramdoc.end_marker(n)}"
                                             for n, _ in paramdoc.NODES) + "\n\nafter\n")
    assert cli.main(["params", "--check", str(doc)]) == 1
    assert cli.main(["params", "--write", str(doc)]) == 0
    assert cli.main(["params", "--check", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith("intro\n") and text.endswith("\nafter\n") and "\nold\n" not in text
    capsys.readouterr()
    assert cli.main(["params", "--markdown"]) == 0
    assert capsys.readouterr().out.strip() == "\n\n".join(paramdoc.markdown_tables().values())
