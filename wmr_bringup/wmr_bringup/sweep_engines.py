"""Where a sweep's runs execute: in this process, a local process pool, or a Ray cluster.

Every engine takes the plan tasks (one per distinct layout) and the run tasks of a sweep and
yields ``(run_task, summary)`` as runs finish, in any order; each run waits for the plan of its
layout, which is computed once. The work itself is :mod:`wmr_bringup.sweep_run`, the same in
every engine, so the same seeds give the same table (wall-time columns aside).

Ray (optional, pinned in requirements/): ``RayEngine`` connects to ``address`` (a running
cluster, e.g. ``ray://head:10001`` or ``auto``) or starts a local instance on the loopback
interface, and ships the WMR packages to the workers with ``runtime_env={'py_modules': [...]}``
(the workers need numpy, scipy, pyyaml and mcap installed, not ROS).
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import pathlib
from typing import Any, Iterator, Sequence

from wmr_bringup.sweep_run import plan_layout, PlanOutcome, PlanTask, run_task, RunTask

Result = tuple[RunTask, dict[str, Any]]
#: The packages a Ray worker imports (shipped with runtime_env py_modules).
PY_MODULES = ('wmr_common', 'wmr_bag', 'wmr_sim', 'wmr_planner', 'wmr_etc_controller',
              'wmr_bringup')


# Ray's switch between a local-only instance (0) and one reachable by other machines.
_LOCAL_ONLY = 'RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER'


class EngineError(RuntimeError):
    """An engine could not start (Ray missing, cluster unreachable)."""


def _failed_plan(task: PlanTask, exc: BaseException) -> PlanOutcome:
    return PlanOutcome(task.layout, {}, f'planner: {type(exc).__name__}: {exc}')


class SerialEngine:
    """Everything in this process, one run after another (``--workers 1``)."""

    name = 'serial'
    workers = 1

    def run(self, plans: Sequence[PlanTask], runs: Sequence[RunTask]) -> Iterator[Result]:
        """Yield ``(task, summary)`` for each run."""
        outcomes = {task.layout: plan_layout(task) for task in plans}
        for task in runs:
            yield task, run_task(task, outcomes[task.layout])

    def close(self) -> None:
        """Nothing to release."""


class LocalEngine:
    """A pool of ``workers`` processes on this machine (forkserver: fresh, ROS-free workers)."""

    name = 'local'

    def __init__(self, workers: int) -> None:
        self.workers = int(workers)
        context = multiprocessing.get_context('forkserver')
        context.set_forkserver_preload(['wmr_bringup.sweep_run'])
        self._pool = concurrent.futures.ProcessPoolExecutor(self.workers, mp_context=context)

    def run(self, plans: Sequence[PlanTask], runs: Sequence[RunTask]) -> Iterator[Result]:
        """Plan the layouts, then run each row as soon as its layout is planned."""
        by_layout: dict[str, list[RunTask]] = {}
        for run in runs:
            by_layout.setdefault(run.layout, []).append(run)
        pending: dict[concurrent.futures.Future, PlanTask | RunTask] = {
            self._pool.submit(plan_layout, plan): plan for plan in plans}
        while pending:
            done, _ = concurrent.futures.wait(
                pending, return_when=concurrent.futures.FIRST_COMPLETED)
            for future in done:
                task = pending.pop(future)
                if isinstance(task, PlanTask):
                    try:
                        outcome = future.result()
                    except Exception as exc:  # a worker died while planning
                        outcome = _failed_plan(task, exc)
                    for run in by_layout.get(task.layout, []):
                        pending[self._pool.submit(run_task, run, outcome)] = run
                    continue
                try:
                    summary = future.result()
                except Exception as exc:  # a worker died: the row says so
                    summary = {'run': task.run, 'seed': task.seed, 'completed': False,
                               'error': f'worker failed: {type(exc).__name__}: {exc}',
                               'robots': {}, 'wall_time': None, 'worker': None}
                yield task, summary

    def close(self) -> None:
        """Stop the worker processes (pending work is cancelled)."""
        self._pool.shutdown(wait=True, cancel_futures=True)


def package_dirs() -> list[str]:
    """Return the source directories of the WMR packages (what ``py_modules`` ships)."""
    import importlib

    dirs = []
    for name in PY_MODULES:
        module = importlib.import_module(name)
        dirs.append(str(pathlib.Path(str(module.__file__)).resolve().parent))
    return dirs


class RayEngine:
    """Ray tasks: a cluster at ``address``, or a local instance on 127.0.0.1 with ``workers``.

    The job's ``runtime_env`` ships the WMR packages (``py_modules``; Ray accepts local
    directories only at the job level, in ``ray.init``). If Ray is already initialised in
    this process (a notebook), that job is used as it is, with its own runtime_env, and left
    running at :meth:`close`.
    """

    name = 'ray'

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        self._saved_env = os.environ.get(_LOCAL_ONLY)
        if address is None:
            # A local instance on the loopback interface only. Ray maps 127.0.0.1 given as
            # the node address to the machine's outward address unless clusters are off
            # (ray._private.services.resolve_ip_for_localhost); this switch is read at import
            # and by every process Ray starts, so it goes into the environment too.
            os.environ[_LOCAL_ONLY] = '0'
        try:
            import ray
        except ImportError:
            raise EngineError('--engine ray needs the ray package: .venv/bin/python -m pip '
                              'install -c requirements/constraints.txt ray') from None
        self._ray = ray
        self._owned = False
        self.runtime_env = {'py_modules': package_dirs()}
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {'include_dashboard': False, 'log_to_driver': False,
                                      'configure_logging': False,
                                      'runtime_env': self.runtime_env}
            if address is None:
                from ray._private import ray_constants
                ray_constants.ENABLE_RAY_CLUSTER = False     # if ray was imported before
                kwargs.update(num_cpus=workers or os.cpu_count() or 1,
                              _node_ip_address='127.0.0.1')
            try:
                # 'local': a new instance even where `ray start` left a cluster address.
                ray.init(address=address or 'local', **kwargs)
            except Exception as exc:
                raise EngineError(f'cannot start or reach Ray at {address or "local"}: '
                                  f'{type(exc).__name__}: {exc}') from None
            self._owned = True
        self.node_ip = str(ray.util.get_node_ip_address())
        cpus = int(ray.cluster_resources().get('CPU', 1))
        self.workers = int(workers) if workers else cpus
        options = {'num_cpus': 1, 'max_retries': 1}
        self._plan = ray.remote(plan_layout).options(**options)
        self._run = ray.remote(run_task).options(**options)

    def run(self, plans: Sequence[PlanTask], runs: Sequence[RunTask]) -> Iterator[Result]:
        """Submit the plans, then the runs on the plans' object refs.

        At most 2 x workers runs are in flight (the rest wait here, so that a huge sweep does
        not flood the scheduler).
        """
        ray = self._ray
        refs = {task.layout: self._plan.remote(task) for task in plans}
        queue = list(runs)[::-1]
        flight = max(2, 2 * self.workers)
        pending: dict[Any, RunTask] = {}
        while queue or pending:
            while queue and len(pending) < flight:
                task = queue.pop()
                pending[self._run.remote(task, refs[task.layout])] = task
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                task = pending.pop(ref)
                try:
                    summary = ray.get(ref)
                except Exception as exc:  # a task that failed twice: the row says so
                    summary = {'run': task.run, 'seed': task.seed, 'completed': False,
                               'error': f'ray task failed: {type(exc).__name__}: '
                                        f'{str(exc).splitlines()[0] if str(exc) else ""}',
                               'robots': {}, 'wall_time': None, 'worker': None}
                yield task, summary

    def close(self) -> None:
        """Shut down the Ray instance this engine started (a joined cluster stays up)."""
        if self._owned:
            self._ray.shutdown()
        if self._saved_env is None:
            os.environ.pop(_LOCAL_ONLY, None)
        else:
            os.environ[_LOCAL_ONLY] = self._saved_env


def make_engine(kind: str, workers: int | None, address: str | None
                ) -> SerialEngine | LocalEngine | RayEngine:
    """Return the engine of ``--engine kind`` (``local`` with one worker: this process)."""
    if kind == 'ray':
        return RayEngine(address, workers)
    count = workers or os.cpu_count() or 1
    if count == 1:
        return SerialEngine()
    return LocalEngine(count)
