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
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
from tqdm import tqdm

from density_planner_ros.analysis.evaluation.config import (DISTANCE_REPLAN, INFLATE,
                                                            EnvironmentSpec, EvaluationSettings,
                                                            load_evaluation_config)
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
from density_planner_ros.core.risk.ground_truth import ground_truth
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
        self._gt_cache: dict[str, tuple[float, float]] = {}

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

    def collision_probability(self, env: Environment, controls: np.ndarray, seed: int
                              ) -> tuple[float, float]:
        """True-system MC collision probability of a plan (cached per plan)."""
        key = hashlib.sha1(np.ascontiguousarray(controls).tobytes()
                           + env.goal.tobytes() + str(env.index).encode()).hexdigest()
        if key not in self._gt_cache:
            sc = build_scenario(self.config, env.start, controls, self.spec.steps_per_segment,
                                list(env.obstacles), horizon=10**6)
            gt = ground_truth(sc, self.settings.rollouts, seed)
            self._gt_cache[key] = (gt.collision_probability, gt.compute_time_s)
        return self._gt_cache[key]

    def run_environment(self, env: Environment, original: PlanResult, seed: int
                        ) -> dict[str, MethodOutcome]:
        """Every method on one environment. Its numbers depend only on the environment,
        its original plan and ``seed`` (the estimators reseed per check, the ground truth
        per environment, the caches return what a fresh computation would), so the
        environments may run in any order and in any process."""
        outs: dict[str, MethodOutcome] = {}
        gt_seed = int(np.random.default_rng([seed, env.attempt, 1]).integers(2**31))
        for method in self.settings.methods:
            o = self.run_method(method, env, original, seed)
            if o.feasible and o.controls is not None:
                o.collision_probability, o.ground_truth_time_s = \
                    self.collision_probability(env, o.controls, gt_seed)
            outs[method] = o
        return outs

    def run(self, seed: int = 0, progress: bool = False,
            on_env: Callable[[Environment, dict[str, MethodOutcome]], None] | None = None,
            jobs: int = 1, scheduler: str | None = None) -> EvaluationReport:
        """Every method on every environment. ``jobs`` > 1: the environments are drawn
        here (in order: which attempts are kept depends on the NLP), then evaluated by
        that many worker processes (:func:`_evaluate_in_worker`); ``scheduler``: the same
        on a Dask cluster (:meth:`_on_cluster`). The report is the same as with one job,
        whatever the number of workers or machines."""
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise ConfigError(f"jobs must be an integer >= 1, got {jobs!r}")
        if scheduler is not None and jobs > 1:
            raise ConfigError("jobs and scheduler exclude each other: the cluster's workers "
                              "are the jobs")
        if scheduler is not None:
            _parse_scheduler(scheduler)          # a bad address fails before any NLP
        t0 = time.perf_counter()
        envs: list[Environment] = []
        outcomes: list[dict[str, MethodOutcome]] = []
        with tqdm(total=self.settings.envs, desc=f"evaluate {self.system}", unit="env",
                  disable=not progress) as bar:
            drawn = environments(self.spec, self.planner, self.settings, seed)
            if scheduler is not None:
                results = self._on_cluster(list(drawn), seed, scheduler)
            elif jobs == 1:
                results = ((env, self.run_environment(env, original, seed))
                           for env, original in drawn)
            else:
                results = self._in_workers(list(drawn), seed, jobs)
            for env, outs in results:
                envs.append(env)
                outcomes.append(outs)
                if on_env is not None:
                    on_env(env, outs)
                bar.update(1)
        last_attempt = envs[-1].attempt if envs else -1
        attempts = last_attempt + 1 if len(envs) >= self.settings.envs else \
            self.settings.max_attempts
        return EvaluationReport(self.system, seed, self.settings, self.spec, envs, outcomes,
                                attempts, time.perf_counter() - t0)

    def _in_workers(self, drawn: list[tuple[Environment, PlanResult]], seed: int, jobs: int
                    ) -> Iterator[tuple[Environment, dict[str, MethodOutcome]]]:
        """(environment, outcomes) in environment order, computed by ``jobs`` spawned
        processes (spawn, not fork: torch and the NLP are not fork-safe), each with an
        Evaluator of its own."""
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init,
                                 initargs=(self.system, self.spec, self.settings)) as pool:
            futures = [pool.submit(_evaluate_in_worker, env, original, seed)
                       for env, original in drawn]
            for (env, _), fut in zip(drawn, futures):
                yield env, fut.result()

    def _on_cluster(self, drawn: list[tuple[Environment, PlanResult]], seed: int,
                    scheduler: str) -> Iterator[tuple[Environment, dict[str, MethodOutcome]]]:
        """(environment, outcomes) in environment order from a Dask cluster.

        Dask distributed rather than Ray: pure-Python wheels (Ray's runtime is a large
        binary with its own object store and dashboard), and its futures are those of
        ``concurrent.futures``, so this is the local pool's loop with another executor.
        ``scheduler`` is ``local:N`` (N worker processes on this machine, on 127.0.0.1) or
        the address of a running scheduler (``tcp://host:8786``; its workers need this
        package, its models and ``OMP_NUM_THREADS=1``). Each worker builds one Evaluator
        per configuration and keeps it (:func:`_evaluate_on_cluster`)."""
        try:
            from dask.distributed import Client, LocalCluster   # local: optional, heavy
        except ImportError as exc:        # pragma: no cover - pinned in requirements.lock
            raise ConfigError("scheduler needs the 'distributed' package") from exc
        local = _parse_scheduler(scheduler)
        cluster = None
        if local is not None:
            cluster = LocalCluster(n_workers=local, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None,
                                   silence_logs=logging.ERROR)
        try:
            with Client(cluster if cluster is not None else scheduler, timeout=30) as client:
                futures = [client.submit(_evaluate_on_cluster, self.system, self.spec,
                                         self.settings, env, original, seed, pure=False)
                           for env, original in drawn]
                for (env, _), fut in zip(drawn, futures):
                    yield env, fut.result()
        except OSError as exc:
            raise ConfigError(f"scheduler {scheduler}: {exc}") from exc
        finally:
            if cluster is not None:
                cluster.close()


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


def _worker_init(system: str, spec: EnvironmentSpec, settings: EvaluationSettings) -> None:
    """A worker process's own Evaluator (its NLP, flow model and caches)."""
    _WORKER["evaluator"] = Evaluator(system, spec, settings)


def _evaluate_in_worker(env: Environment, original: PlanResult, seed: int
                        ) -> dict[str, MethodOutcome]:
    return _WORKER["evaluator"].run_environment(env, original, seed)


def _evaluate_on_cluster(system: str, spec: EnvironmentSpec, settings: EvaluationSettings,
                         env: Environment, original: PlanResult, seed: int
                         ) -> dict[str, MethodOutcome]:
    """One environment in a Dask worker, with the worker's Evaluator of this configuration
    (built on its first task: the NLP, flow model and caches)."""
    key = hashlib.sha256(pickle.dumps((system, spec, settings))).hexdigest()
    if key not in _WORKER:
        _WORKER[key] = Evaluator(system, spec, settings)
    return _WORKER[key].run_environment(env, original, seed)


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
