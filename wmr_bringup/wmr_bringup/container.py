"""All nodes of all robots in one process, on one executor (``run_scenario.py --single-process``).

What a component container does for C++ nodes: the simulator, controller and planner nodes of
every robot are constructed in this process, each with its own command-line arguments
(``--ros-args --params-file FILE -r __ns:=/robotN``, exactly what the runner gives the separate
processes), and one ``SingleThreadedExecutor`` serves them all. Topics, parameters, namespaces
and the nodes' code are unchanged; only the process layout differs. The simulators keep their
physics threads (on a wall-derived clock), as in their own processes.

Usage::

    python -m wmr_bringup.container MANIFEST.yaml

``MANIFEST.yaml`` lists the nodes to construct at start, and where the planners' list appears
later (the runner writes it once the simulators, controllers and the recorder are connected:
constructed in this process, a planner has no start-up to overlap with the connecting)::

    nodes:        # constructed at start, in this order
      - {kind: sim, name: robot1.sim_node, namespace: /robot1, params_file: ...}
      - {kind: controller, name: robot1.controller_node, namespace: /robot1, params_file: ...}
    planners_file: DIR/params/planners.yaml   # {nodes: [{kind: planner, ...}]}, when written
    executor: events          # optional: events or single (default), see below

On SIGINT or SIGTERM the controllers are destroyed first (each sends its zero command), then
the planners, then the simulators. Exit codes: 0 stopped cleanly; 2 a node refused its
parameters (one FATAL line naming it) or a bad manifest.

Executor. ``single`` (the manifest default): rclpy's ``SingleThreadedExecutor``, which
rebuilds its wait set (about 90 entities for one robot) in every cycle. ``events``: rclpy's
C++ ``EventsExecutor`` (``rclpy.experimental``), which runs the callbacks as the middleware
reports them; the runner asks for it (Fig. 1 lockstep tracking 1.1-1.2 s instead of 3.2-3.3
s; 8 robots at real time: the slowest controller at 97 Hz instead of 31 Hz). Its Jazzy
version cannot call a subscription callback that takes the message info (``SystemError``);
none of the nodes has one.

Environment (measurement aids): ``WMR_CONTAINER_EXECUTOR=events|single`` overrides the
manifest's executor; ``WMR_CONTAINER_PROFILE=FILE`` writes a cProfile of the process to FILE.
"""

from __future__ import annotations

import os
import pathlib
import sys
import time
from typing import Any, Callable

import yaml

#: The node class of each kind (module, class name), imported on first use.
KINDS = {'sim': ('wmr_sim.sim_node', 'SimNode'),
         'controller': ('wmr_etc_controller.controller_node', 'ControllerNode'),
         'planner': ('wmr_planner.planner_node', 'PlannerNode')}
#: Destruction order at shutdown.
STOP_ORDER = ('controller', 'planner', 'sim')
#: Executors a manifest (or ``WMR_CONTAINER_EXECUTOR``) may name.
EXECUTORS = ('single', 'events')


class ManifestError(ValueError):
    """A malformed manifest; the message names the file and the entry."""


def read_manifest(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Return the node entries of a manifest (``{nodes: [...]}``), each checked."""
    try:
        data = yaml.safe_load(pathlib.Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        text = ' '.join(str(exc).split())
        raise ManifestError(f'manifest {path}: cannot read: {text}') from None
    if not isinstance(data, dict) or not isinstance(data.get('nodes', []), list):
        raise ManifestError(f'manifest {path}: expected a mapping with a list "nodes"')
    entries = data.get('nodes', [])
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or entry.get('kind') not in KINDS \
                or not entry.get('name'):
            raise ManifestError(f'manifest {path}: nodes[{i}]: needs kind (one of '
                                f'{sorted(KINDS)}) and name, got {entry!r}')
    return entries


def node_arguments(entry: dict[str, Any]) -> list[str]:
    """Return the node's own ``--ros-args`` (parameters file, namespace), as for a process."""
    args = ['--ros-args']
    if entry.get('params_file'):
        args += ['--params-file', str(entry['params_file'])]
    if entry.get('namespace'):
        args += ['-r', f"__ns:={entry['namespace']}"]
    return args


def read_executor(path: str | os.PathLike, environ: dict[str, str] | None = None) -> str:
    """Return the executor of a manifest: ``WMR_CONTAINER_EXECUTOR``, its key, or 'single'."""
    value = (os.environ if environ is None else environ).get('WMR_CONTAINER_EXECUTOR')
    where = 'WMR_CONTAINER_EXECUTOR'
    if not value:
        data = yaml.safe_load(pathlib.Path(path).read_text()) or {}
        value, where = data.get('executor') or 'single', f'manifest {path}: executor'
    if value not in EXECUTORS:
        raise ManifestError(f'{where}: expected one of {list(EXECUTORS)}, got {value!r}')
    return str(value)


def write_manifest(path: pathlib.Path, entries: list[dict[str, Any]],
                   planners_file: pathlib.Path | None = None,
                   executor: str | None = None) -> pathlib.Path:
    """Write a manifest (atomically: the container may be polling for it)."""
    data: dict[str, Any] = {'nodes': entries}
    if planners_file is not None:
        data['planners_file'] = str(planners_file)
    if executor is not None:
        data['executor'] = executor
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_text(yaml.safe_dump(data, sort_keys=False))
    tmp.replace(path)
    return path


class Container:
    """The nodes of one process and their executor (see the module docstring)."""

    def __init__(self, executor: str = 'single') -> None:
        from rclpy.executors import SingleThreadedExecutor

        # The default context, as in a node's own process (nodes and their threads call
        # rclpy.ok() without a context).
        self.executor_name = executor
        if executor == 'events':
            from rclpy.experimental import EventsExecutor
            self.executor = EventsExecutor()
        else:
            self.executor = SingleThreadedExecutor()
        self.nodes: list[tuple[str, Any]] = []

    def add(self, entry: dict[str, Any]) -> Any:
        """Construct one node of the manifest and add it to the executor."""
        import importlib

        module_name, class_name = KINDS[entry['kind']]
        cls = getattr(importlib.import_module(module_name), class_name)
        node = cls(cli_args=node_arguments(entry))
        self.nodes.append((entry['kind'], node))
        self.executor.add_node(node)
        return node

    def spin(self, stop: Callable[[], bool], poll: Callable[[], None],
             every: float = 0.1) -> None:
        """Serve callbacks until ``stop()``; call ``poll()`` every ``every`` seconds."""
        import rclpy

        last = time.monotonic()
        while not stop() and rclpy.ok():
            self.executor.spin_once(timeout_sec=every)
            now = time.monotonic()
            if now - last >= every:
                last = now
                poll()

    def close(self) -> None:
        """Destroy the nodes (controllers, planners, simulators) and the executor."""
        for kind in STOP_ORDER:
            for node_kind, node in self.nodes:
                if node_kind != kind:
                    continue
                try:
                    self.executor.remove_node(node)
                    node.destroy_node()
                except Exception as exc:  # keep destroying the others
                    print(f'container: {node.get_name()}: destroy failed: {exc}',
                          file=sys.stderr)
        self.nodes = []
        self.executor.shutdown()


def main(argv: list[str] | None = None) -> int:
    """Run the container; return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 1:
        print('usage: python -m wmr_bringup.container MANIFEST.yaml', file=sys.stderr)
        return 2
    manifest = pathlib.Path(argv[0])
    try:
        entries = read_manifest(manifest)
        planners_file = yaml.safe_load(manifest.read_text()).get('planners_file')
        executor = read_executor(manifest)
    except ManifestError as exc:
        print(f'container: {exc}', file=sys.stderr)
        return 2
    import rclpy
    from rclpy.exceptions import ParameterException

    from wmr_common.node_main import init_node_process
    from wmr_common.parameters import ParameterError
    from wmr_planner.planning import limit_blas_threads

    blas = limit_blas_threads(1)  # noqa: F841 (as planner_node: held for the process)
    # Physics threads and the executor share the GIL (as in sim_node's main).
    sys.setswitchinterval(0.001)
    stop = init_node_process()        # signals only set a flag, as in the nodes' processes
    container = Container(executor)
    status = 0
    pending = [pathlib.Path(planners_file)] if planners_file else []

    def poll() -> None:
        if pending and pending[0].exists():
            for entry in read_manifest(pending.pop()):
                container.add(entry)

    try:
        for entry in entries:
            container.add(entry)
        print(f'container: {len(container.nodes)} node(s) on one executor '
              f'({container.executor_name})', file=sys.stderr, flush=True)
        container.spin(lambda: bool(stop), poll)
    except (ParameterError, ParameterException, ManifestError) as exc:
        rclpy.logging.get_logger('container').fatal(str(exc))
        status = 2
    except KeyboardInterrupt:
        pass
    finally:
        container.close()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    if os.environ.get('WMR_CONTAINER_PROFILE'):      # cProfile of the whole process
        import cProfile
        cProfile.run('code = main()', os.environ['WMR_CONTAINER_PROFILE'])
        sys.exit(locals()['code'])
    sys.exit(main())
