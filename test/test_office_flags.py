"""``density-planner demo --map office``: every flag of the other demos honoured or refused
with one line (demo/office.py office_options, and the CLI before any node starts)."""
from __future__ import annotations

import subprocess
import sys

import pytest

from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.demo.office import office_options, office_overrides
from density_planner_ros.core.world.demo_worlds import load_world, world_path


def test_honoured_flags_become_the_office_nodes_parameters():
    opts = office_options(estimator="stepwise", seed=7, rate=2.0,
                          params={"grid_navigator": {"max_attempts": 5},
                                  "path_monitor": {"samples": 400}})
    assert opts == {"simulator": {"seed": 7, "rate": 2.0},
                    "path_monitor": {"estimator": "stepwise", "samples": 400},
                    "grid_navigator": {"max_attempts": 5}}
    wfile = world_path("car_office")
    over = office_overrides(wfile, load_world(wfile), opts)
    assert over["simulator"]["seed"] == 7 and over["simulator"]["execute_segments"] == 0
    assert over["path_monitor"]["estimator"] == "stepwise"
    assert over["path_monitor"]["costmap_topic"] == "map"     # the loop's own kept


@pytest.mark.parametrize("flags, word", [
    ({"system": "hovercraft"}, "--system hovercraft"),
    ({"scenario": "car_default"}, "--scenario"),
    ({"namespace": "r1"}, "--namespace"),
    ({"execute_segments": 2}, "--execute-segments"),
    ({"use_sim_time": False}, "--use-sim-time false"),
    ({"params": {"replanner": {"segments": 4}}}, "not replanner"),
])
def test_a_flag_the_office_loop_cannot_honour_is_refused_naming_it(flags, word):
    with pytest.raises(ConfigError) as exc:
        office_options(**flags)
    assert word in str(exc.value) and "\n" not in str(exc.value)


def test_the_cli_refuses_before_starting_a_node(tmp_path):
    out = subprocess.run([sys.executable, "-m", "density_planner_ros.cli", "demo", "--map",
                          "office", "--scenario", "car_default", "--log-dir",
                          str(tmp_path / "logs")], capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--scenario" in lines[0], out.stderr
    assert not (tmp_path / "logs").exists()
