"""The evaluation run: every method on every environment of one system
(:class:`Evaluator`), in this process, in spawned worker processes or on a Dask cluster,
the report the same whatever ran it (:func:`evaluate`).
"""
from __future__ import annotations

import hashlib
import logging
import multiprocessing
import pickle
import time
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from tqdm import tqdm

from density_planner_ros.analysis.evaluation.config import (DISTANCE_REPLAN, INFLATE,
                                                            EnvironmentSpec, EvaluationSettings,
                                                            load_evaluation_config,
                                                            runs_algorithm_1)
from density_planner_ros.analysis.evaluation.environments import Environment, environments
from density_planner_ros.analysis.evaluation.report import EvaluationReport, MethodOutcome
from density_planner_ros.core.density.flow import make_flow
from density_planner_ros.core.model.config import ConfigError, SystemConfig, load_system_config
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.planning.algorithm1 import (CachedChecker, Replanner,
                                                          direct_replanner)
from density_planner_ros.core.planning.nlp_planner import (PlannerSettings, PlanResult,
                                                           ReferencePlanner)
from density_planner_ros.core.planning.replan_settings import ReplannerSettings
from density_planner_ros.core.risk import ReachEstimator
from density_planner_ros.core.risk.distance import DistanceTest
from density_planner_ros.core.risk.ground_truth import SequentialTruth, sequential_truth
from density_planner_ros.core.world.scenario import build_scenario

class Evaluator:
    """Runs every method on every environment of one system."""

    def __init__(self, system: str, spec: EnvironmentSpec, settings: EvaluationSettings,
                 config: SystemConfig | None = None):
        self.system = system
        self.config = config or load_system_config(system)
        self.spec = spec
        self.settings = settings
        self.planner = ReferencePlanner(self.config, PlannerSettings(
            segments=spec.segments, steps_per_segment=spec.steps_per_segment,
            goal_tolerance=spec.goal_tolerance))
        self.uncertainty = InitialUncertainty.from_config(self.config)
        self._replanners: dict[str, Replanner] = {}
        self._flow = None
        self._gt_cache: dict[str, SequentialTruth] = {}

    def replanner(self, method: str, seed: int) -> Replanner:
        if method not in self._replanners:
            if self._flow is None:
                self._flow = make_flow(self.settings.flow, self.config)
            distance = DISTANCE_REPLAN.match(method)
            safety = float(method[3:]) if distance else 0.0
            st = ReplannerSettings(
                threshold=(0.0 if method == "reach" or distance
                           else float(self.settings.threshold)),
                budget=self.settings.budget, search=self.settings.search,
                goal_tolerance=self.spec.goal_tolerance,
                replan_inflate=max(float(self.settings.replan_inflate), safety),
                max_nlp_calls=int(self.settings.max_nlp_calls))
            def plan(s, g, o, n, w):  # one NLP (and its cache of built problems) for all
                return self.planner.plan(s, g, o, segments=n, warm_start=w)

            if distance:
                rp = Replanner(self.config, CachedChecker(DistanceTest(safety), self._flow),
                               plan, st)
            elif method == "reach":
                rp = Replanner(self.config, CachedChecker(ReachEstimator(
                    samples=self.settings.samples, seed=seed), self._flow), plan, st)
            else:
                rp = direct_replanner(self.config, st, estimator=self.settings.estimator,
                                      samples=self.settings.samples, seed=seed,
                                      flow=self._flow, planner_settings=self.planner.settings)
                rp.plan = plan
            self._replanners[method] = rp
        return self._replanners[method]

    def run_method(self, method: str, env: Environment, original: PlanResult,
                   seed: int) -> MethodOutcome:
        spec = self.spec
        if method == "original":
            return MethodOutcome(method, True, "NLP plan", original.solve_time_s,
                                 original.controls.copy())
        m = INFLATE.match(method)
        if m:
            d = float(method[2:])
            # the same NLP call as ``original`` (cold start), only the obstacles inflated
            plan = self.planner.plan(env.start, env.goal, env.obstacles, segments=spec.segments,
                                     inflate=d)
            ok = plan.success and plan.collision_free
            reason = "NLP plan keeps the safety distance" if ok else plan.message
            return MethodOutcome(method, ok, reason, plan.solve_time_s,
                                 plan.controls.copy() if ok else None)
        rp = self.replanner(method, seed)
        res = rp.run(env.start, env.goal, env.obstacles, self.uncertainty, spec.segments,
                     spec.steps_per_segment, initial_plan=original)
        return MethodOutcome(method, res.feasible, res.reason,
                             original.solve_time_s + res.time_s,
                             res.controls.copy() if res.feasible else None,
                             estimated_risk=res.total_risk if res.feasible else None,
                             time_to_first_safe_s=res.time_to_first_safe_s,
                             perturbed=list(res.perturbed), nlp_calls=res.nlp_calls,
                             risk_calls=res.risk_calls)

    def truth(self, env: Environment, controls: np.ndarray, seed: int) -> SequentialTruth:
        """True-system collision probability of a plan, stopped once decided against the
        threshold at the looks of the settings (cached per plan: methods that return the
        same plan share its rollouts)."""
        key = _plan_key(env, controls)
        if key not in self._gt_cache:
            sc = build_scenario(self.config, env.start, controls, self.spec.steps_per_segment,
                                list(env.obstacles), horizon=10**6)
            self._gt_cache[key] = sequential_truth(
                sc, float(self.settings.threshold), self.settings.looks(), seed,
                min_events=self.settings.truth_min_collisions)
        return self._gt_cache[key]

    def run(self, seed: int = 0, progress: bool = False, jobs: int = 1,
            scheduler: str | None = None) -> EvaluationReport:
        """Every method on every environment. The environments are drawn here, in order
        (which attempts are kept depends on the NLP); each (environment, method) is one
        planning task and each distinct feasible plan one truth task, run here
        (``jobs`` 1), by ``jobs`` spawned worker processes or on a Dask ``scheduler``
        (:meth:`_on_cluster`). A task's result depends only on its inputs and ``seed``
        (the estimators reseed per check, the truth per environment, the caches return
        what a fresh computation would), so the report is the same whatever ran the
        tasks, in whatever order."""
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise ConfigError(f"jobs must be an integer >= 1, got {jobs!r}")
        if scheduler is not None and jobs > 1:
            raise ConfigError("jobs and scheduler exclude each other: the cluster's workers "
                              "are the jobs")
        if scheduler is not None:
            _parse_scheduler(scheduler)          # a bad address fails before any NLP
        t0 = time.perf_counter()
        drawn = environments(self.spec, self.planner, self.settings, seed)
        with tqdm(total=self.settings.envs, desc=f"evaluate {self.system}", unit="env",
                  disable=not progress) as bar:
            if scheduler is not None:
                envs, outcomes = self._on_cluster(drawn, seed, scheduler, bar)
            elif jobs == 1:
                envs, outcomes = self._tasks(_Inline(self), drawn, seed, bar)
            else:
                ctx = multiprocessing.get_context("spawn")  # torch, the NLP: not fork-safe
                with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
                    envs, outcomes = self._tasks(_Remote(pool, self), drawn, seed, bar)
        last_attempt = envs[-1].attempt if envs else -1
        attempts = last_attempt + 1 if len(envs) >= self.settings.envs else \
            self.settings.max_attempts
        return EvaluationReport(self.system, seed, self.settings, self.spec, envs, outcomes,
                                attempts, time.perf_counter() - t0)

    def _tasks(self, run: "_Inline | _Remote", drawn: Iterator[tuple[Environment, PlanResult]],
               seed: int, bar: tqdm) -> tuple[list[Environment], list[dict[str, MethodOutcome]]]:
        """The planning tasks of every drawn environment (submitted as soon as it is drawn,
        the Algorithm 1 methods first: they take longest), then one truth task per distinct
        feasible plan as its first plan comes back."""
        order = sorted(self.settings.methods, key=lambda m: not runs_algorithm_1(m))
        envs: list[Environment] = []
        outcomes: list[dict[str, MethodOutcome]] = []
        plans: dict[Future, tuple[int, str]] = {}
        truths: dict[str, Future] = {}                  # plan key -> its truth task
        waiting: dict[Future, list[tuple[int, MethodOutcome]]] = {}
        open_tasks: list[int] = []                      # per environment: tasks to come
        pending: set[Future] = set()

        def collect(done: set[Future]) -> None:
            for fut in done:
                if fut in plans:
                    i, method = plans.pop(fut)
                    o = outcomes[i][method] = fut.result()
                    open_tasks[i] -= 1
                    if o.feasible and o.controls is not None:
                        key = _plan_key(envs[i], o.controls)
                        if key not in truths:
                            truths[key] = run.submit("truth", envs[i], o.controls,
                                                     truth_seed(seed, envs[i]))
                            pending.add(truths[key])
                            waiting[truths[key]] = []
                        if truths[key] in waiting:
                            waiting[truths[key]].append((i, o))
                            open_tasks[i] += 1
                        else:                           # already measured for another method
                            o.set_truth(truths[key].result())
                else:
                    for i, o in waiting.pop(fut):
                        o.set_truth(fut.result())
                        open_tasks[i] -= 1
            bar.n = sum(n == 0 for n in open_tasks)
            bar.refresh()

        for env, original in drawn:
            envs.append(env)
            outcomes.append({})
            open_tasks.append(len(order))
            for method in order:
                fut = run.submit("plan", method, env, original, seed)
                plans[fut] = (env.index, method)
                pending.add(fut)
            done = {f for f in pending if f.done()}
            pending -= done
            collect(done)
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            pending -= done
            collect(done)
        return envs, [{m: outs[m] for m in self.settings.methods} for outs in outcomes]

    def _on_cluster(self, drawn: Iterator[tuple[Environment, PlanResult]], seed: int,
                    scheduler: str, bar: tqdm
                    ) -> tuple[list[Environment], list[dict[str, MethodOutcome]]]:
        """The tasks of :meth:`_tasks` on a Dask cluster.

        Dask distributed rather than Ray: pure-Python wheels (Ray's runtime is a large
        binary with its own object store and dashboard), and its executor's futures are
        those of ``concurrent.futures``, so this is the local pool's loop with another
        executor. ``scheduler`` is ``local:N`` (N worker processes on this machine, a
        scheduler on 127.0.0.1 reached over tcp) or the address of a running scheduler
        (``tcp://host:8786``; its workers need this package, its models and
        ``OMP_NUM_THREADS=1``). Each worker builds one Evaluator per configuration and
        keeps it (:func:`_on_worker`)."""
        try:
            from dask.distributed import Client, LocalCluster   # local: optional, heavy
        except ImportError as exc:        # pragma: no cover - pinned in requirements.lock
            raise ConfigError("scheduler needs the 'distributed' package") from exc
        local = _parse_scheduler(scheduler)
        cluster = None
        if local is not None:
            cluster = LocalCluster(n_workers=local, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", protocol="tcp", dashboard_address=None,
                                   silence_logs=logging.ERROR)
        try:
            with Client(cluster if cluster is not None else scheduler, timeout=30) as client:
                return self._tasks(_Remote(client.get_executor(pure=False), self), drawn,
                                   seed, bar)
        except OSError as exc:
            raise ConfigError(f"scheduler {scheduler}: {exc}") from exc
        finally:
            if cluster is not None:
                cluster.close()


def truth_seed(seed: int, env: Environment) -> int:
    """The seed of the true-system rollouts of every plan of ``env`` (one per environment:
    the same plan gets the same rollouts whichever method returned it)."""
    return int(np.random.default_rng([seed, env.attempt, 1]).integers(2**31))


def _plan_key(env: Environment, controls: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(controls).tobytes() + env.goal.tobytes()
                        + str(env.index).encode()).hexdigest()


class _Inline:
    """Runs a task here at once and returns its finished future (``jobs`` 1)."""

    def __init__(self, evaluator: Evaluator):
        self.evaluator = evaluator

    def submit(self, task: str, *args: Any) -> Future:
        fut: Future = Future()
        fut.set_result(_run_task(self.evaluator, task, *args))
        return fut


class _Remote:
    """Submits a task to an executor's worker processes, with what a worker needs to build
    its own Evaluator (the system, spec and settings)."""

    def __init__(self, executor: Executor, evaluator: Evaluator):
        self.executor = executor
        self.build = (evaluator.system, evaluator.spec, evaluator.settings)

    def submit(self, task: str, *args: Any) -> Future:
        return self.executor.submit(_on_worker, self.build, task, *args)


def _run_task(ev: Evaluator, task: str, *args: Any) -> Any:
    """A planning task (method, environment, original plan, seed) -> MethodOutcome without
    its truth, or a truth task (environment, controls, truth seed) -> SequentialTruth."""
    if task == "plan":
        method, env, original, seed = args
        return ev.run_method(method, env, original, seed)
    env, controls, seed = args
    return ev.truth(env, controls, seed)


def _parse_scheduler(scheduler: str) -> int | None:
    """N of ``local:N`` (None for a scheduler address); a one-line error otherwise."""
    if not isinstance(scheduler, str) or not scheduler:
        raise ConfigError(f"scheduler must be 'local:N' or an address, got {scheduler!r}")
    if scheduler.startswith("local:"):
        n = scheduler[len("local:"):]
        if not (n.isdigit() and int(n) >= 1):
            raise ConfigError(f"scheduler {scheduler!r}: local:N needs N >= 1 workers")
        return int(n)
    if "://" not in scheduler:
        raise ConfigError(f"scheduler {scheduler!r}: expected local:N or an address such as "
                          f"tcp://host:8786")
    return None



_WORKER: dict[str, Evaluator] = {}


def _on_worker(build: tuple[str, EnvironmentSpec, EvaluationSettings], task: str, *args: Any
               ) -> Any:
    """One task in a worker process, with the worker's Evaluator of this configuration
    (built on its first task: the NLP, flow model and caches, kept for the next)."""
    key = hashlib.sha256(pickle.dumps(build)).hexdigest()
    if key not in _WORKER:
        _WORKER[key] = Evaluator(*build)
    return _run_task(_WORKER[key], task, *args)


def evaluate(system: str, *, seed: int | None = None, config_path: str | Path | None = None,
             family: str | None = None, progress: bool = False, jobs: int = 1,
             scheduler: str | None = None, **overrides: Any) -> EvaluationReport:
    """Load the configuration, apply ``overrides`` and run the evaluation (``jobs``
    worker processes or a Dask ``scheduler``, :meth:`Evaluator.run`) on the environments
    of ``family`` (default: the default family) drawn with ``seed``, by default the
    configuration's ``report_seed``."""
    config, spec, settings = load_evaluation_config(system, config_path, family, **overrides)
    run_seed = settings.report_seed if seed is None else seed
    return Evaluator(system, spec, settings, config).run(run_seed, progress=progress, jobs=jobs,
                                                         scheduler=scheduler)
