"""The documentation's graph, topic/service table, parameter tables (docs/nodes.md) and
launch arguments (docs/workspace.md) are generated from the code (tools/readme_tables.py);
this fails when they drift apart."""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "readme_tables.py"
_spec = importlib.util.spec_from_file_location("readme_tables", TOOL)
tables = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tables)


def test_the_generated_tables_of_docs_match_the_code(domain_id):
    # the tool constructs the nodes (not spun): on a domain of its own
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    out = subprocess.run([sys.executable, str(TOOL), "--check"], capture_output=True,
                         text=True, env=env, timeout=240, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]


def test_a_stale_section_is_rewritten_and_markers_are_required():
    from density_planner_ros.graph.interfaces import INTERFACES
    stale = ("intro\n<!-- BEGIN readme_tables: interfaces -->\n| `old_topic` |\n"
             "<!-- END readme_tables: interfaces -->\ntail\n")
    new = tables.render(stale, {"interfaces": tables.interfaces_table})
    assert "old_topic" not in new and new.startswith("intro\n") and new.endswith("tail\n")
    assert all(f"`{i.name}`" in new for i in INTERFACES)
    assert tables.render(new, {"interfaces": tables.interfaces_table}) == new
    with pytest.raises(SystemExit, match="expected"):
        tables.render("no markers\n", {"interfaces": tables.interfaces_table})
    # every launch argument is in its table, with its default
    text = tables.launch_arguments()
    for name in ("namespace", "use_sim_time", "log_level", "record"):
        assert f"| `{name}` |" in text
