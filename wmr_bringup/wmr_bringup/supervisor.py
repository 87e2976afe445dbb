"""Start ROS 2 nodes as supervised child processes, without ROS 2 launch.

Each child runs in its own process group with its output in a log file of its own, and dies with
the supervisor (``setpriv --pdeathsig``; a ``kill -9`` of the supervisor leaves no orphans).
:meth:`Supervisor.stop_all` stops the children in a given order of stages (the children of a
stage together) with SIGINT (rclpy's clean shutdown: bags are finalised), then SIGTERM, then
SIGKILL, each after a grace period.

No rclpy here: this module only manages processes.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
from typing import Iterable, Mapping, Sequence


def ros_args(*, params: Mapping[str, object] | None = None,
             params_file: os.PathLike | str | None = None,
             remaps: Mapping[str, str] | None = None, namespace: str = '',
             node_name: str = '', log_level: str = '') -> list[str]:
    """Build the standard ``--ros-args`` tail: ``-p``, ``--params-file``, ``-r``, ``__ns``.

    Values are written in the YAML form rclpy parses for ``-p name:=value`` (lists as
    ``[a, b]``, booleans lower case, strings quoted when they would parse as something else).
    """
    args = ['--ros-args']
    if namespace:
        args += ['-r', f'__ns:={namespace}']
    if node_name:
        args += ['-r', f'__node:={node_name}']
    for src, dst in (remaps or {}).items():
        args += ['-r', f'{src}:={dst}']
    if params_file:
        args += ['--params-file', str(params_file)]
    for name, value in (params or {}).items():
        args += ['-p', f'{name}:={_yaml_value(value)}']
    if log_level:
        args += ['--log-level', log_level]
    return args


def _yaml_value(value: object) -> str:
    """Format one parameter value as the YAML that ``-p name:=value`` parses back to it."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_yaml_value(v) for v in value) + ']'
    return "'" + str(value).replace("'", "''") + "'"


@dataclasses.dataclass
class Child:
    """One supervised process: a name, its command line and its log file."""

    name: str
    argv: Sequence[str]
    log_path: pathlib.Path
    stop_timeout: float = 10.0
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    expected_exit: bool = False

    @property
    def running(self) -> bool:
        """Tell whether the process has been started and has not exited."""
        return self.proc is not None and self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        """Exit status (negative: killed by that signal); None while running or not started."""
        return None if self.proc is None else self.proc.poll()

    def log_tail(self, lines: int = 15) -> str:
        """Return the last ``lines`` lines of the child's log."""
        try:
            text = self.log_path.read_text(errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.splitlines()[-lines:])


class Supervisor:
    """Start, watch and stop a set of child processes (see the module docstring)."""

    def __init__(self, log_dir: os.PathLike | str, env: Mapping[str, str] | None = None) -> None:
        self.log_dir = pathlib.Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.children: list[Child] = []
        self._pdeathsig = shutil.which('setpriv')

    def start(self, name: str, argv: Sequence[str], stop_timeout: float = 10.0) -> Child:
        """Start ``argv`` as child ``name``, its stdout and stderr in ``log_dir/name.log``."""
        if any(c.name == name for c in self.children):
            raise ValueError(f'a child named {name!r} exists already')
        log_path = self.log_dir / f'{name.replace("/", "_")}.log'
        command = list(argv)
        if self._pdeathsig:
            command = [self._pdeathsig, '--pdeathsig', 'TERM', '--'] + command
        child = Child(name, list(argv), log_path, stop_timeout)
        log = open(log_path, 'ab', buffering=0)
        try:
            child.proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, env=self.env,
                                          start_new_session=True)
        finally:
            log.close()
        child.started_at = time.monotonic()
        self.children.append(child)
        return child

    def python(self, name: str, module: str, args: Sequence[str] = (),
               stop_timeout: float = 10.0) -> Child:
        """Start ``python -m module args`` with this interpreter."""
        return self.start(name, [sys.executable, '-m', module, *args], stop_timeout)

    def failed(self) -> list[Child]:
        """Children that exited without being asked to."""
        return [c for c in self.children
                if c.returncode is not None and not c.expected_exit]

    def stop(self, child: Child) -> int | None:
        """Stop one child: SIGINT, then SIGTERM, then SIGKILL, each after its grace period."""
        return self.stop_together([child])[child.name]

    def stop_together(self, children: Sequence[Child]) -> dict[str, int | None]:
        """Stop children at once: SIGINT to all, then SIGTERM, SIGKILL to those still running.

        Each escalation waits for every child still running up to its grace period (the
        children's longest ``stop_timeout`` for SIGINT, 3 s for the others), so a stage of
        n children takes as long as its slowest one, not the sum of them.
        """
        for child in children:
            child.expected_exit = True
        running = [c for c in children if c.running]
        signalled = list(running)
        longest = max((c.stop_timeout for c in running), default=0.0)
        for sig, grace in ((signal.SIGINT, longest), (signal.SIGTERM, 3.0),
                           (signal.SIGKILL, 3.0)):
            for child in running:
                assert child.proc is not None            # running implies started
                try:
                    os.killpg(child.proc.pid, sig)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + grace
            for child in running:
                assert child.proc is not None
                try:
                    child.proc.wait(timeout=max(0.0, end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
            running = [c for c in running if c.running]
            if not running:
                break
        # The process groups may hold grandchildren (the ROS wheels re-exec python): reap them.
        for child in signalled:
            assert child.proc is not None
            try:
                os.killpg(child.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        return {c.name: c.returncode for c in children}

    def stop_all(self, order: Iterable[str | Sequence[str]] = ()) -> dict[str, int | None]:
        """Stop the named children first, stage by stage in ``order``, then the rest.

        An element of ``order`` is a child's name or a group of names (a stage): the
        children of a stage are stopped together (:meth:`stop_together`), the stages one
        after the other; the children not named follow one by one, in reverse start order.
        """
        by_name = {c.name: c for c in self.children}
        stages: list[list[Child]] = []
        seen: set[str] = set()
        for element in order:
            names = [element] if isinstance(element, str) else list(element)
            stage = [by_name[n] for n in names if n in by_name and n not in seen]
            seen.update(c.name for c in stage)
            if stage:
                stages.append(stage)
        stages += [[c] for c in reversed(self.children) if c.name not in seen]
        codes: dict[str, int | None] = {}
        for stage in stages:
            codes.update(self.stop_together(stage))
        return codes

    def __enter__(self) -> 'Supervisor':
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()
