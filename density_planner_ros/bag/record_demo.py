"""Record a ``density-planner demo`` run with ``mcap_recorder`` (how ``bags/`` is made).

    python -m density_planner_ros.bag.record_demo --system car --out bags/car_demo.mcap

Starts the recorder on a fresh ROS domain (localhost discovery), runs the demo on the same
domain as its own process (exactly ``density-planner demo --system S --domain-id D``), then
stops the recorder with SIGINT, which closes the file. Extra arguments after ``--`` go to
the demo. Prints the demo's summary and the bag's ``info``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

from density_planner_ros.bag.reader import BagReader
from density_planner_ros.bag.recorder_process import start_recorder


def record_demo(system: str, out: str | Path, domain_id: int, demo_args: Sequence[str] = (),
                log_dir: str | Path | None = None, settle: float = 1.0) -> tuple[int, dict]:
    from density_planner_ros.bringup import ros_env
    out = Path(out)
    env = ros_env(domain_id)
    logs = Path(log_dir) if log_dir else out.with_suffix("").with_name(out.stem + "_logs")
    logs.mkdir(parents=True, exist_ok=True)
    rec = start_recorder(out, env=env, log=logs / "mcap_recorder.log", overwrite=True)
    code = 1
    try:
        time.sleep(settle)                 # the recorder is up before the first node
        cmd = [sys.executable, "-m", "density_planner_ros.cli", "demo", "--system", system,
               "--domain-id", str(domain_id), "--log-dir", str(logs), *demo_args]
        code = subprocess.run(cmd, env=env).returncode
    finally:
        time.sleep(0.5)                    # the last messages in flight
        rec_code = rec.stop()
    if rec_code != 0:
        raise RuntimeError(f"mcap_recorder exited with {rec_code}: {rec.log_text()[-2000:]}")
    return code, BagReader(out).info()


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(prog="record_demo", description=__doc__.splitlines()[0])
    p.add_argument("--system", choices=("car", "hovercraft"), default="car")
    p.add_argument("--out", required=True, help="the .mcap to write (replaced if it exists)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="default: $ROS_DOMAIN_ID or one from the pid")
    p.add_argument("--log-dir", default=None)
    a = p.parse_args(argv)
    domain = a.domain_id if a.domain_id is not None else (
        int(os.environ["ROS_DOMAIN_ID"]) if os.environ.get("ROS_DOMAIN_ID", "").isdigit()
        else 1 + os.getpid() % 100)
    code, info = record_demo(a.system, a.out, domain, extra, a.log_dir)
    print(json.dumps(info, indent=1))
    return code


if __name__ == "__main__":
    raise SystemExit(main())
