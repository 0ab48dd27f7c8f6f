"""The command line's habits: shipped scenario and world names wherever files are taken,
the two kinds of file told apart, "did you mean", a default in every flag's help, no torch
before the input is checked, and ``train``/``calibrate`` leaving the shipped checkpoints
alone without ``--force``."""
from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from density_planner_ros.cli import main as cli_main
from density_planner_ros.cli.common import input_file
from density_planner_ros.cli.main import build_parser
from density_planner_ros.resources import share_path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "config" / "scenarios" / "car_rare.yaml"
WORLD = ROOT / "config" / "worlds" / "car_default.yaml"


def _models_digest() -> dict[str, str]:
    """sha256 of every file of the shipped models/ directory (checkpoints and manifest)."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(share_path("models").iterdir()) if p.is_file()}


def _one_line_error(capsys, code: int) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, (code, err)
    return err[0]


def _usage_error(capsys, argv: list[str]) -> str:
    """An argparse refusal: exit 2 with one line on stderr."""
    with pytest.raises(SystemExit) as exc:
        cli_main(argv)
    return _one_line_error(capsys, exc.value.code)


# ----------------------------------------------------------------- names and file kinds
@pytest.mark.parametrize("name,kind,folder", [
    ("car_rare", "scenario", "scenarios"), ("car_rare.yaml", "scenario", "scenarios"),
    ("hovercraft_climb_two", "scenario", "scenarios"), ("car_default", "world", "worlds"),
    ("car_office", "world", "worlds")])
def test_shipped_names_resolve_to_the_config_files(name, kind, folder):
    want = ROOT / "config" / folder / (Path(name).stem + ".yaml")
    assert input_file(name, kind, "--x").resolve() == want.resolve()


def test_risk_by_name_is_the_risk_of_the_file(capsys):
    outs = []
    for scenario in ("car_rare", str(SCENARIO)):
        assert cli_main(["risk", "--scenario", scenario, "--samples", "300", "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        out["segments"] = [{k: v for k, v in s.items() if k != "compute_time_s"}
                           for s in out["segments"]]
        outs.append({k: out[k] for k in ("total_risk", "total_risk_upper", "segments",
                                         "reference_controls", "safe")})
    assert outs[0] == outs[1]
    assert outs[0]["reference_controls"] == [[1.0, 0.0], [1.0, 0.3]]


@pytest.mark.parametrize("argv,hint", [
    (["risk", "--scenario", "car_default"], "this is a world file"),
    (["risk", "--scenario", str(WORLD)], "this is a world file"),
    (["ground-truth", "--scenario", "hovercraft_default"], "this is a world file"),
    (["demo", "--world", "car_rare"], "this is a risk scenario"),
    (["demo", "--scenario", str(SCENARIO)], "this is a risk scenario"),
], ids=["risk world name", "risk world file", "ground-truth world name", "demo scenario name",
        "demo --scenario alias with a scenario file"])
def test_a_world_for_a_scenario_and_back_names_the_command_that_takes_it(capsys, argv, hint):
    line = _one_line_error(capsys, cli_main(argv))
    want = "use demo --world" if "world file" in hint else "use risk --scenario"
    assert hint in line and want in line and argv[-1] in line, line


def test_heatmap_refuses_a_world_before_making_its_directory(tmp_path, capsys):
    out = tmp_path / "figs"
    line = _one_line_error(capsys, cli_main(["heatmap", "--scenario", "car_office",
                                             "--out", str(out)]))
    assert "use demo --world car_office" in line and not out.exists()


def test_a_missing_scenario_lists_the_shipped_ones(capsys):
    line = _one_line_error(capsys, cli_main(["risk", "--scenario", "nonexistent"]))
    assert "scenario file nonexistent does not exist" in line and "car_rare" in line


# ----------------------------------------------------------------- did you mean
@pytest.mark.parametrize("argv,meant", [
    (["rsik", "--scenario", "car_rare"], "risk"),
    (["risk", "--scenario", "car_rare", "--estimator", "impotance"], "importance"),
    (["risk", "--scenario", "car_rare", "--flow", "exakt"], "exact"),
    (["topic", "ecko", "/odom"], "echo"),
])
def test_a_typo_in_a_choice_gets_did_you_mean(capsys, argv, meant):
    line = _usage_error(capsys, argv)
    assert f"did you mean {meant!r}?" in line, line


@pytest.mark.parametrize("argv,meant", [
    (["risk", "--scenario", "car_rar"], "car_rare"),
    (["demo", "--world", "car_defualt"], "car_default"),
    (["demo", "-p", "simulater:rate=2"], "simulator"),
    (["demo", "--system", "hovercarft"], "hovercraft"),
    (["risk", "--scenario", "car_rare", "--robot", "rpp_difdrive"], "rpp_diffdrive"),
    (["train", "--robot", "cra"], "car"),
])
def test_a_typo_in_a_name_gets_did_you_mean(capsys, argv, meant):
    line = _one_line_error(capsys, cli_main(argv))
    assert f"did you mean {meant!r}?" in line, line


# ----------------------------------------------------------------- help
def _subparsers(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub
                for inner, subsub in _subparsers(sub):
                    yield f"{name} {inner}", subsub


def test_every_flag_has_help_and_every_optional_value_flag_a_default():
    parser = build_parser()
    assert "``" not in parser.description and ":func:" not in parser.description
    missing = []
    commands = list(_subparsers(parser))
    assert {"risk", "demo", "train", "calibrate", "topic echo", "param get", "bag info",
            "bag play", "replay"} <= {n for n, _ in commands}
    for name, sub in commands:
        formatter = sub._get_formatter()
        for action in sub._actions:
            if not action.option_strings or isinstance(action, argparse._HelpAction):
                continue
            text = formatter._get_help_string(action) if action.help else ""
            if not text or (action.nargs != 0 and not action.required
                            and "default" not in text):
                missing.append(f"{name} {action.option_strings[0]}: {text!r}")
    assert not missing, "\n".join(missing)


# ----------------------------------------------------------------- no torch before the checks
@pytest.mark.parametrize("argv", [
    ["risk", "--scenario", "nonexistent"],
    ["risk", "--scenario", "car_default"],
    ["risk", "--scenario", "car_rare", "--samples", "5"],
    ["train", "--system", "car", "--out", "models/car.pt"],
    ["risk", "--scenario", "car_rare", "--bogus"],
    ["risk", "--scenario", "car_rare", "--estimator", "importanse"],
    ["rsik"],
    ["demo", "--world", "nowhere"],
    ["ros2", "topic", "hz", "/odom", "--window", "0"],
], ids=["missing file", "world for a scenario", "bad --samples", "shipped --out", "bad flag",
        "bad choice", "bad command", "missing world", "ros2 bad value"])
def test_input_errors_are_found_before_torch_is_imported(argv):
    """Argument and path errors answer before torch, rclpy, numpy or the other heavy
    packages are imported (what makes them answer at once); checked in a fresh interpreter
    by what sys.modules holds, not by a time."""
    code = ("import json, sys\n"
            "from density_planner_ros.cli import main\n"
            "try:\n"
            f"    code = main({argv!r})\n"
            "except SystemExit as exc:            # argparse's usage errors\n"
            "    code = exc.code\n"
            "heavy = sorted(m for m in sys.modules if m.split('.')[0] in\n"
            "               ('torch', 'rclpy', 'matplotlib', 'scipy', 'numpy', 'casadi'))\n"
            "print(json.dumps({'code': code, 'heavy': heavy}))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["code"] == 2 and out["heavy"] == [], out
    assert "error:" in res.stderr.strip().splitlines()[-1], res.stderr


# ----------------------------------------------------------------- shipped checkpoints
@pytest.mark.parametrize("argv", [
    ["train", "--system", "car", "--out", "models/car.pt", "--epochs", "1"],
    ["train", "--system", "hovercraft", "--arch", "trajectory",
     "--out", "models/manifest.json"],
    ["calibrate", "--system", "car", "--out", "models/car_trajectory.pt", "--draws", "600"],
])
def test_train_and_calibrate_refuse_a_shipped_checkpoint_without_force(capsys, argv):
    before = _models_digest()
    argv = [str(share_path("models", Path(a).name)) if a.startswith("models/") else a
            for a in argv]
    line = _one_line_error(capsys, cli_main(argv))
    assert "shipped" in line and "--force" in line, line
    assert _models_digest() == before


def test_train_writes_its_out_and_leaves_the_shipped_models_alone(tmp_path, capsys):
    from density_planner_ros.core.density.network import load_checkpoint
    from density_planner_ros.core.model.config import load_system_config
    before = _models_digest()
    data = tmp_path / "car.npz"
    assert cli_main(["generate-data", "--system", "car", "--trajectories", "300", "--seed",
                     "5", "--out", str(data), "--quiet"]) == 0
    out = tmp_path / "nets" / "car_small.pt"
    assert cli_main(["train", "--system", "car", "--data", str(data), "--epochs", "1",
                     "--hidden", "16", "--layers", "1", "--batch-size", "256",
                     "--out", str(out), "--quiet"]) == 0
    printed = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert printed["checkpoint"] == str(out)
    model = load_checkpoint(out, load_system_config("car"))
    assert model.provenance == "foreign" and model.metadata["data_seed"] == 5
    assert model.metadata["epochs"] == 1
    assert _models_digest() == before


def test_calibrate_writes_a_copy_by_default(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = _models_digest()
    assert cli_main(["calibrate", "--system", "car", "--draws", "600", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["written"] and Path(rec["checkpoint"]) == Path("data/models/car_trajectory.pt")
    assert (tmp_path / "data" / "models" / "car_trajectory.pt").is_file()
    assert _models_digest() == before


# ----------------------------------------------------------------- service call's request
def test_a_yaml_request_fills_nested_messages_and_sequences_of_messages():
    from geometry_msgs.msg import Point, Pose, PoseArray
    from rcl_interfaces.srv import SetParameters

    from density_planner_ros.cli.ros2.service import set_message_fields
    from density_planner_ros.cli.ros2.session import ToolError
    msg = set_message_fields(PoseArray(), {"header": {"frame_id": "map"}, "poses": [
        {"position": {"x": 1, "y": 2.5}}, {"orientation": {"w": 1.0}}]})
    want = PoseArray()
    want.header.frame_id = "map"
    want.poses = [Pose(position=Point(x=1.0, y=2.5)), Pose()]
    want.poses[1].orientation.w = 1.0
    assert msg == want
    req = set_message_fields(SetParameters.Request(), {"parameters": [
        {"name": "rate", "value": {"type": 3, "double_value": 2}}]})
    assert req.parameters[0].name == "rate" and req.parameters[0].value.double_value == 2.0
    with pytest.raises(ToolError, match="no field 'nope'"):
        set_message_fields(PoseArray(), {"nope": 1})
    with pytest.raises(ToolError, match="field 'frame_id'"):
        set_message_fields(PoseArray(), {"header": {"frame_id": 3}})
    with pytest.raises(ToolError, match="field 'poses'"):
        set_message_fields(PoseArray(), {"poses": 1.0})
    with pytest.raises(ToolError, match="field 'header'"):
        set_message_fields(PoseArray(), {"header": "map"})


def test_commands_read_the_environments_bytecode_cache_whoever_starts_them(tmp_path):
    """A command started outside make (no PYTHONPYCACHEPREFIX; bytecode writing off, as
    some shells set it) reads the compiled modules make's runs keep in .venv/pycache
    instead of compiling torch again; a cache the caller chose is left alone."""
    import os
    cache = Path(sys.prefix) / "pycache"
    assert cache.is_dir(), f"{cache}: make's runs compile into it (Makefile)"
    probe = ["-c", "import sys, density_planner_ros.cli; print(sys.pycache_prefix)"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPYCACHEPREFIX"}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    out = subprocess.run([sys.executable, *probe], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == str(cache), out.stderr
    env["PYTHONPYCACHEPREFIX"] = str(tmp_path)
    out = subprocess.run([sys.executable, *probe], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == str(tmp_path), out.stderr


#: the module of the command line's entry point (the package's ``main`` is its function)
_MAIN = sys.modules[cli_main.__module__]


def _parser_whose_command_raises(exc: BaseException) -> argparse.ArgumentParser:
    """A top-level parser whose one command raises ``exc``."""
    def command(_args):
        raise exc
    p = argparse.ArgumentParser(prog="density-planner")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("risk").set_defaults(func=command)
    return p


def _raised_from_interrupt() -> RuntimeError:
    try:
        try:
            raise KeyboardInterrupt("SIGTERM")
        except KeyboardInterrupt as interrupt:
            raise RuntimeError("a library's own error") from interrupt
    except RuntimeError as exc:
        return exc


@pytest.mark.parametrize("exc", [KeyboardInterrupt("SIGTERM"), _raised_from_interrupt()],
                         ids=["interrupt", "an error caused by an interrupt"])
def test_an_interrupted_command_ends_with_one_line_and_exit_130(capsys, monkeypatch, exc):
    monkeypatch.setattr(_MAIN, "build_parser", lambda: _parser_whose_command_raises(exc))
    assert cli_main(["risk"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["density-planner risk: interrupted (SIGTERM)"], err


def test_an_error_not_caused_by_an_interrupt_is_raised_as_it_is(monkeypatch):
    monkeypatch.setattr(_MAIN, "build_parser",
                        lambda: _parser_whose_command_raises(RuntimeError("a bug")))
    with pytest.raises(RuntimeError, match="a bug"):
        cli_main(["risk"])
