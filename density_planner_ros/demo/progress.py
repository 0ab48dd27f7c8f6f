"""What the demo says while it runs, and why a run failed (ROS-free: fed plain dicts).

:class:`Progress` turns what the demo's monitor sees -- nodes appearing on the graph,
``/sim_events``, ``/replanner/status``, ``/clock``, the risk reports -- into one line per
thing a user waits for: each node up (seconds after the demo started it), each verified
plan (repaired or not, with its bound against the threshold), each hold and why, each
segment k/n, a run that found no plan and why; and, after ``QUIET_AFTER`` s without a
line, what the run is waiting for (a node not up yet, the replanner's job and for how
long, from its /diagnostics; the risk checks answered; the simulated clock's pace), so a
slow machine is never silent. :meth:`Progress.diagnosis` explains a run
that did not reach the goal, from figures measured during the run: the simulated clock's
pace against wall time (CPU overload), the risk check's time against the replanner's
continuation budget (an estimator too slow for the loop), the lowest bound any candidate
reached (no safe perturbation), a node that exited.
"""
from __future__ import annotations

import math
import os
from typing import Any, Callable, Sequence

#: the replanner's default budget of one on-the-move run [s] (config/nodes/replanner.yaml)
CONTINUATION_TIME = 0.6
#: wall seconds without a line after which the demo says what it is waiting for (below the
#: 5 s a user should wait for the first word once the nodes are up) ...
QUIET_AFTER = 4.0
#: ... and how often it repeats that while nothing else happens
WAITING_EVERY = 10.0


def _number(v: Any) -> float | None:
    """A /diagnostics value as a finite number (None: empty or not a number)."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _bound(v: Any) -> str:
    return "n/a" if v is None or not math.isfinite(float(v)) else f"{float(v):.2g}"


class Progress:
    """One line per step of the run (module doc); ``emit`` prints it, ``clock`` is the
    demo's wall clock in seconds since it started the first node."""

    def __init__(self, emit: Callable[[str], None], clock: Callable[[], float],
                 threshold: float, rate: float = 1.0,
                 continuation_time: float = CONTINUATION_TIME) -> None:
        self.emit = emit
        self.clock = clock
        self.threshold = float(threshold)
        self.rate = float(rate)
        self.continuation_time = float(continuation_time)
        self.up: dict[str, float] = {}
        self.holds: set[int] = set()
        self.clock_samples: list[tuple[float, float]] = []    # (wall s, simulated s)
        self.check_times: list[float] = []                    # risk checks' compute time [s]
        self.lowest_bound: float | None = None                # over every run's candidates
        self.runs = {"plan": 0, "infeasible": 0, "error": 0}
        self.last_problem = ""
        self.diagnostics: dict[str, dict[str, str]] = {}     # node -> its /diagnostics values
        self.last_line = -math.inf                            # wall s of the last line
        self.waiting = False                                  # the last line said "waiting"

    def say(self, text: str, waiting: bool = False) -> None:
        self.last_line, self.waiting = self.clock(), waiting
        self.emit(f"[{self.last_line:6.1f} s] {text}")

    # ------------------------------------------------------------------ inputs
    def on_nodes(self, names: Sequence[str], started: dict[str, float]) -> None:
        """The node names now on the graph; ``started``: when the demo started each."""
        for name in sorted(set(names) & set(started)):
            if name not in self.up:
                self.up[name] = self.clock()
                self.say(f"{name} up ({self.up[name] - started[name]:.1f} s after its start)")

    def on_diagnostics(self, node: str, values: dict[str, str]) -> None:
        """A node's latest /diagnostics values (key -> text), by node name."""
        self.diagnostics[node] = dict(values)

    def tick(self, started: Sequence[str]) -> None:
        """Called every fraction of a second: after ``QUIET_AFTER`` s without a line (once
        a node is up; ``WAITING_EVERY`` s after a waiting line) say what the run waits for;
        ``started``: the nodes the demo has started so far."""
        silent = self.clock() - self.last_line
        if not self.up or silent < (WAITING_EVERY if self.waiting else QUIET_AFTER):
            return
        missing = [n for n in started if n not in self.up]
        rep = self.diagnostics.get("replanner", {})
        job, running = rep.get("job", ""), _number(rep.get("job_running_s"))
        if missing:
            what = f"{', '.join(missing)} not up yet"
        elif job:
            what = f"the replanner is planning {job}" + (
                f" ({running:.1f} s so far on its clock)" if running is not None else "")
        else:
            what = "the next hold, plan or segment"
        extra = []
        checks = _number(self.diagnostics.get("risk_estimator", {}).get("successes"))
        if checks is not None:
            extra.append(f"{checks:.0f} risk checks answered")
        pace = self.clock_pace()
        if pace is not None and pace < 0.9 * self.rate:
            extra.append(f"simulated clock at {pace:.2f}x wall time")
        self.say(f"waiting: {what}" + (f" ({'; '.join(extra)})" if extra else ""),
                 waiting=True)

    def on_clock(self, sim_s: float) -> None:
        self.clock_samples.append((self.clock(), float(sim_s)))
        if len(self.clock_samples) > 2000:
            del self.clock_samples[:1000]

    def on_check_time(self, seconds: float) -> None:
        if math.isfinite(seconds) and seconds > 0:
            self.check_times.append(float(seconds))

    def on_event(self, ev: dict[str, Any]) -> None:
        kind = ev.get("event")
        if kind == "holding" and int(ev.get("hold_id", 0)) not in self.holds:
            self.holds.add(int(ev.get("hold_id", 0)))
            self.say(f"hold {ev.get('hold_id')}: {ev.get('reason') or 'waiting'} "
                     f"(after {ev.get('executed_segments', 0)} segments): waiting for a "
                     f"verified plan")
        elif kind == "segment_start":
            k = int(ev.get("index", ev.get("segment", 0)))
            self.say(f"segment {int(ev.get('executed_segments', 0)) + 1} (plan "
                     f"{ev.get('plan_id')} segment {k + 1}/{ev.get('verified_segments')} "
                     f"verified)")
        elif kind == "plan_rejected":
            self.say(f"simulator refused plan {ev.get('plan_id')}: {ev.get('reason')}")
        elif kind in ("goal_reached", "collision"):
            self.say(f"{kind.replace('_', ' ')} after {ev.get('executed_segments')} segments, "
                     f"min clearance {_bound(ev.get('min_clearance'))} m")

    def on_status(self, st: dict[str, Any]) -> None:
        kind = st.get("event", "")
        self.runs[kind] = self.runs.get(kind, 0) + 1
        for v in (st.get("best_candidate_risk"),
                  st.get("total_risk_upper") if kind == "plan" or st.get("feasible") else None):
            if v is not None and math.isfinite(float(v)) and float(v) > 0:
                self.lowest_bound = float(v) if self.lowest_bound is None else \
                    min(self.lowest_bound, float(v))
        where = (f"hold {st.get('hold_id')}" if st.get("hold_id")
                 else f"plan {st.get('continues')} segment {int(st.get('segment', -1)) + 1}")
        if kind == "plan":
            thr = st.get("threshold") or self.threshold
            how = (f"repaired segments {[p + 1 for p in st.get('perturbed', [])]} (bound "
                   f"before {_bound(st.get('initial_total_risk_upper'))})"
                   if st.get("perturbed") else "verified as planned")
            self.say(f"plan {st.get('plan_id')} for {where}: {how}, risk bound "
                     f"{_bound(st.get('total_risk_upper'))} <= {thr:.2g}, "
                     f"{st.get('segments')} segments, {float(st.get('time_s', 0)):.1f} s")
        else:
            self.last_problem = str(st.get("reason", ""))
            self.say(f"no plan for {where} ({kind}): {self.last_problem}")

    # ------------------------------------------------------------------ diagnosis
    def clock_pace(self) -> float | None:
        """Simulated seconds per wall second over the run (None: too few /clock samples)."""
        s = self.clock_samples
        if len(s) < 2 or s[-1][0] - s[0][0] < 2.0:
            return None
        return (s[-1][1] - s[0][1]) / (s[-1][0] - s[0][0])

    def median_check_time(self) -> float | None:
        t = sorted(self.check_times)
        return t[len(t) // 2] if t else None

    def diagnosis(self, outcome: str, expected: Sequence[str]) -> list[str]:
        """Why the run did not reach the goal, each line with a hint (module doc)."""
        out: list[str] = []
        if outcome.startswith("crash"):
            out.append(f"a node died ({outcome.removeprefix('crash: ')}): its log tail "
                       f"is below; rerun with --log-dir to keep the logs")
        missing = [n for n in expected if n not in self.up]
        if missing:
            out.append(f"never seen on the graph: {', '.join(missing)} (check "
                       f"ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE and its log)")
        pace = self.clock_pace()
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
        if pace is not None and pace < 0.6 * self.rate:
            out.append(f"CPU overload: simulated time ran at {pace:.2f}x wall time "
                       f"(asked {self.rate:g}x), load average {load:.1f} on "
                       f"{os.cpu_count()} cores: stop other jobs or give a longer --timeout")
        check = self.median_check_time()
        if check is not None and check > self.continuation_time:
            out.append(f"estimator too slow for the loop: a risk check takes {check:.2f} s "
                       f"(median of {len(self.check_times)}), the continuation budget is "
                       f"{self.continuation_time:g} s: use --estimator importance, or "
                       f"-p replanner:continuation_time=... with a slower --rate")
        if self.runs.get("plan", 0) == 0 and self.lowest_bound is not None \
                and self.lowest_bound > self.threshold:
            out.append(f"no safe perturbation: the lowest bound any candidate reached was "
                       f"{self.lowest_bound:.2g} > threshold {self.threshold:.2g}: the world "
                       f"may be too tight for this uncertainty (last reason: "
                       f"{self.last_problem})")
        if not out and outcome == "timeout":
            out.append(f"timeout with {self.runs.get('plan', 0)} verified plans, "
                       f"{self.runs.get('infeasible', 0)} infeasible and "
                       f"{self.runs.get('error', 0)} failed runs"
                       + (f" (last: {self.last_problem})" if self.last_problem else "")
                       + ": give a longer --timeout")
        return out
