"""Compare two `density-planner evaluate --json` reports environment by environment.

    python tools/evaluation_diff.py OLD.json NEW.json
    python tools/evaluation_diff.py HEAD~3:docs/evaluation/car_evaluation.json \
        docs/evaluation/car_evaluation.json

An argument ``REV:PATH`` is read from git. Environments are matched by their start and
obstacles (the generator keeps a candidate only if the `original` NLP plan is
collision-free, so a change to the NLP can shift which candidates make up the 20); per
method it prints how many shared environments have another outcome (feasibility,
collision probability or controls) and which: how the evaluation's changes in
CHANGELOG.md were measured.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path


def load(arg: str) -> dict:
    """A report from a file, or from git for ``REV:PATH``."""
    if ":" in arg and not Path(arg).exists():
        return json.loads(subprocess.check_output(["git", "show", arg]))
    return json.loads(Path(arg).read_text())


def key(env: dict) -> str:
    return json.dumps([env["start"], env["obstacles"]])


def outcome(o: dict) -> tuple:
    return o.get("feasible"), o.get("collision_probability"), o.get("controls")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    args = ap.parse_args()
    old, new = load(args.old), load(args.new)
    by_key = {key(e): e for e in old["environments"]}
    new_keys = {key(e) for e in new["environments"]}
    shared = [(by_key[key(e)], e) for e in new["environments"] if key(e) in by_key]
    print(f"{len(shared)} shared environments; only in the new report: candidates "
          f"{[e['attempt'] for e in new['environments'] if key(e) not in by_key]}; only in "
          f"the old: {[e['attempt'] for e in old['environments'] if key(e) not in new_keys]}")
    threshold = new["threshold"]
    for m in new["methods"]:
        changed = [(b["attempt"], a["outcomes"][m], b["outcomes"][m]) for a, b in shared
                   if outcome(a["outcomes"][m]) != outcome(b["outcomes"][m])]
        feasible = [e["outcomes"][m] for e in new["environments"] if e["outcomes"][m]["feasible"]]
        above = sum(o["collision_probability"] > threshold for o in feasible)
        print(f"{m}: {len(feasible)} feasible, {above} above the threshold; other outcome on "
              f"{len(changed)} shared: " + ", ".join(
                  f"{c} ({o['feasible']}, {o.get('collision_probability')} -> {n['feasible']}, "
                  f"{n.get('collision_probability')})" for c, o, n in changed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
