"""The `reach-ca` command line (reach_ca.commands.cli), run in-process through `main(argv)`.

Covers the documented contract: exit codes (0 safe, 1 unsafe, 2 invalid input, 3 unavailable),
the JSON keys and their types, the figure, error messages that name the key, every shipped
scenario's expected outcome, and the plug-in registry for `demo` / `campaign`. Designs run with
few nonlinear samples to keep the suite quick; the verifier runs at its default resolution, since
the scenario files' claim ("safe after design") is about that verifier.
"""

import contextlib
import io
import json
import math
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from matplotlib.image import imread

from reach_ca.commands import cli

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "config" / "scenarios"
HEAD_ON = str(SCENARIOS / "head_on.yaml")
FAST = ["--nonlinear-samples", "4"]

# The keys README.md documents for `reach-ca design --json`, with their JSON types.
DESIGN_KEYS = {
    "scenario": str, "status": str, "verified_margin_m": float, "worst_time_s": float,
    "worst_intruder": str, "margin_before_m": float, "separation_m": float,
    "planned_shortfall_m": float, "binding": dict, "dt_s": float, "steps": int, "alpha": list,
    "q": list, "q_units": list, "objective_fixed_directions": float, "objective": float,
    "refinement_gain": float, "solves": int, "direction_starts": int, "nonlinear_max_excursion_m": float,
    "timings_s": dict,
}


def run(argv):
    """main(argv) -> (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


def design_json(path, *extra):
    code, out, err = run(["design", str(path), "--json", *FAST, *extra])
    assert "Traceback" not in err
    return code, json.loads(out), err


@pytest.fixture(scope="module")
def head_on(tmp_path_factory):
    """One JSON design of head_on with the figure written alongside: (code, dict, png path)."""
    png = tmp_path_factory.mktemp("fig") / "head_on.png"
    code, data, _ = design_json(HEAD_ON, "--plot", str(png))
    return code, data, png


# --------------------------------------------------------------------------- head_on

def test_design_head_on_is_safe_with_exit_code_0(head_on):
    code, data, _ = head_on
    assert code == cli.EXIT_SAFE
    assert data["status"] == "safe"
    assert data["verified_margin_m"] >= 0.0
    assert data["margin_before_m"] < 0.0        # the encounter needs designing
    assert data["planned_shortfall_m"] == 0.0


def test_design_json_has_the_documented_keys_and_types(head_on):
    _, data, _ = head_on
    for key, kind in DESIGN_KEYS.items():
        assert key in data, key
        value = data[key]
        if kind is float:
            assert isinstance(value, (int, float)) and not isinstance(value, bool), key
            assert math.isfinite(value), key
        else:
            assert isinstance(value, kind), key
    steps = data["steps"]
    assert steps == round(5.0 / data["dt_s"]) == 20
    assert len(data["alpha"]) == steps and all(0.0 <= a <= 1.0 for a in data["alpha"])
    assert len(data["q"]) == steps and all(len(row) == 3 for row in data["q"])
    assert all(isinstance(v, float) for row in data["q"] for v in row)
    assert len(data["q_units"]) == 3 and all(isinstance(u, str) for u in data["q_units"])
    assert set(data["binding"]) == {"time_s", "intruder"}
    assert data["binding"]["intruder"] == data["worst_intruder"] == "intruder_1"
    assert 0.0 <= data["worst_time_s"] <= 5.0 and 0.0 < data["binding"]["time_s"] <= 5.0
    assert {"solve", "refine", "verify", "total"} <= set(data["timings_s"])
    assert all(v >= 0.0 for v in data["timings_s"].values())
    assert data["nonlinear_max_excursion_m"] >= 0.0
    assert data["separation_m"] == 1.0 and data["scenario"] == "head_on"


def test_design_plot_writes_a_png(head_on):
    _, _, png = head_on
    assert png.stat().st_size > 10_000
    image = imread(png)
    assert image.ndim == 3 and image.shape[2] in (3, 4)
    assert image.shape[0] >= 800 and image.shape[1] >= 1200      # ~14 x 10 in at ~120 dpi
    assert image[..., :3].std() > 0.05                            # not a blank canvas


def test_design_text_summary_names_status_margins_and_controls():
    code, out, err = run(["design", HEAD_ON, *FAST])
    assert code == 0 and err == ""
    for needle in ("SAFE", "verified margin", "margin before", "planned shortfall", "binding",
                   "nonlinear check", "refinement", "timings", "alpha_k", "tau_x [N m]", "dF [N]"):
        assert needle in out, needle
    table = [line for line in out.splitlines() if line.strip()[:3].strip().isdigit()]
    assert len(table) == 20                                       # one row per step


def test_verify_prints_only_the_verification():
    code, out, _ = run(["verify", HEAD_ON, "--samples-per-step", "4"])
    assert code == 0
    assert "verified margin" in out and "before design" in out and "intruder_1" in out
    assert "alpha_k" not in out and "timings" not in out


def test_plot_subcommand_writes_the_figure(tmp_path):
    png = tmp_path / "sub" / "fig.png"
    code, out, _ = run(["plot", HEAD_ON, "--out", str(png), "--nonlinear-samples", "0",
                        "--samples-per-step", "2"])
    assert code == 0 and png.is_file() and str(png) in out
    assert imread(png).shape[0] >= 800


# --------------------------------------------------------------------------- invalid input

def _without(key: str, path: Path) -> Path:
    data = yaml.safe_load(Path(HEAD_ON).read_text())
    del data[key]
    data["vehicle_file"] = str(SCENARIOS / data["vehicle_file"])   # keep it resolvable from tmp
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("command", ["design", "verify", "plot"])
def test_missing_key_gives_exit_2_and_names_the_key(tmp_path, command):
    bad = _without("separation", tmp_path / "bad.yaml")
    argv = [command, str(bad)] + (["--out", str(tmp_path / "x.png")] if command == "plot" else [])
    code, out, err = run(argv)
    assert code == cli.EXIT_INVALID
    assert err.startswith("error: ") and "'separation'" in err
    assert "Traceback" not in err and out == ""
    assert not (tmp_path / "x.png").exists()


def test_malformed_values_give_exit_2_without_traceback(tmp_path):
    data = yaml.safe_load(Path(HEAD_ON).read_text())
    data["vehicle_file"] = str(SCENARIOS / data["vehicle_file"])
    data["control_bound"] = 5                                        # not a mapping
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    code, _, err = run(["design", str(bad)])
    assert code == cli.EXIT_INVALID and err.startswith("error: ") and "Traceback" not in err


def test_missing_file_and_bad_yaml_give_exit_2(tmp_path):
    code, _, err = run(["design", str(tmp_path / "nope.yaml")])
    assert code == 2 and "not found" in err
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: [unclosed\n")
    code, _, err = run(["design", str(broken)])
    assert code == 2 and "YAML" in err


def test_usage_errors_return_2_and_help_returns_0():
    assert run([])[0] == 2
    assert run(["design"])[0] == 2
    assert run(["design", HEAD_ON, "--nonlinear-samples", "-1"])[0] == 2
    code, out, _ = run(["--help"])
    assert code == 0 and "design" in out and "verify" in out and "plot" in out


# --------------------------------------------------------------------------- every scenario

@pytest.mark.parametrize("name", ["diverging", "crossing", "two_intruders"])
def test_scenario_designs_safe_from_overlapping_tubes(name):
    code, data, _ = design_json(SCENARIOS / f"{name}.yaml")
    assert data["scenario"] == name
    assert data["margin_before_m"] < 0.0, "the undesigned tubes should overlap"
    assert code == 0 and data["status"] == "safe" and data["verified_margin_m"] >= 0.0


def test_two_intruders_bind_both():
    code, out, _ = run(["verify", str(SCENARIOS / "two_intruders.yaml"), "--json"])
    data = json.loads(out)
    assert code == 0 and [i["id"] for i in data["intruders"]] == ["head_on", "crosser"]
    for it in data["intruders"]:
        assert it["margin_before_m"] < 0.0 and 0.0 <= it["margin_after_m"] < 0.05   # both bind


def test_infeasible_is_reported_unsafe_with_exit_1():
    code, data, _ = design_json(SCENARIOS / "infeasible.yaml")
    assert code == cli.EXIT_UNSAFE
    assert data["status"] == "unsafe"
    assert data["verified_margin_m"] < 0.0 and data["planned_shortfall_m"] > 0.0


# --------------------------------------------------------------------------- plug-ins

def _plugin(tmp_path, monkeypatch, name, body):
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(body))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)


def test_plugin_module_is_registered_and_run(tmp_path, monkeypatch):
    _plugin(tmp_path, monkeypatch, "rc_fake_plugin", '''
        """Fake command for the registry test."""
        def add_arguments(parser):
            parser.add_argument("--answer", type=int, default=0)
        def run(args):
            print("ran", args.answer)
            return args.answer
    ''')
    monkeypatch.setattr(cli, "PLUGINS", cli.PLUGINS + (("fake", "rc_fake_plugin"),))
    code, out, _ = run(["fake", "--answer", "1"])
    assert code == 1 and out.strip() == "ran 1"
    assert "Fake command" in run(["--help"])[1]


def test_absent_plugin_is_not_offered(monkeypatch):
    monkeypatch.setattr(cli, "PLUGINS", (("ghost", "reach_ca.no_such_module_here"),))
    assert "ghost" not in run(["--help"])[1]
    assert run(["ghost"])[0] == 2                                   # argparse: invalid choice


def test_broken_plugin_explains_and_exits_3(tmp_path, monkeypatch):
    _plugin(tmp_path, monkeypatch, "rc_broken_plugin", "import rc_module_that_does_not_exist\n")
    monkeypatch.setattr(cli, "PLUGINS", (("broken", "rc_broken_plugin"),))
    code, _, err = run(["broken", "--anything"])
    assert code == cli.EXIT_FAILURE
    assert "unavailable" in err and "rc_module_that_does_not_exist" in err
    assert run(["design", "--help"])[0] == 0                        # the rest still works


def test_every_command_imports_where_its_dependencies_are_installed():
    """A command may be unavailable only for a third-party module that is not installed (no rclpy,
    no pyulog): one that fails on the package's own code (a name moved between modules) is broken
    for every user, and the docs test below would only skip."""
    import importlib

    parser = cli.build_parser()
    broken = {}
    for name, module_name in cli.PLUGINS:
        if name not in parser.unavailable:
            continue
        try:
            importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.split(".")[0] != "reach_ca":
                continue    # an optional dependency missing here
            broken[name] = repr(exc)
        except Exception as exc:  # noqa: BLE001 - every failure is the finding
            broken[name] = repr(exc)
    assert not broken, f"commands broken by the package's own code: {broken}"


def test_docs_cli_lists_every_flag_of_every_subcommand():
    """docs/cli.md's flag reference is the parser's own (commands.clidoc): a flag added to a
    command and not to the page, or one left on the page after it went, fails here by name."""
    from reach_ca.commands import clidoc

    parser = cli.build_parser()
    if parser.unavailable:      # their flags are unknown here (e.g. no rclpy): the page cannot be compared
        pytest.skip(f"commands that did not import: {sorted(parser.unavailable)}")
    commands = clidoc.parser_commands(parser)
    assert {"design", "verify", "plot", "demo", "campaign", "campaign report", "params", "replay", "fleet",
            "fleet-demo"} <= {words for words, _ in commands}
    text = (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    block = text[text.index(clidoc.BEGIN.split(" (")[0]):text.index(clidoc.END)]
    sections = {s.split("`", 2)[1].removeprefix("reach-ca "): s for s in block.split("\n### ")[1:]}
    missing = [f"reach-ca {words} {option}" for words, sub in commands for action in sub._actions
               for option in action.option_strings
               if option not in ("-h", "--help") and f"`{option}" not in sections.get(words, "")]
    assert not missing, f"flags missing from docs/cli.md: {missing}; run python -m reach_ca.commands.clidoc " \
                        "--write docs/cli.md"
    assert clidoc.replaced(text, clidoc.flag_reference(parser), "docs/cli.md") == text, \
        "docs/cli.md's generated flags differ from the parser; run python -m reach_ca.commands.clidoc --write docs/cli.md"
