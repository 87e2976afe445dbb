"""Simulators of one process see each other directly, as intra-process communication would.

Each simulator checks its robot's disc against the other robots' (``other_robots``), whose
positions come from their ``sim/ground_truth``. With N robots that is N (N - 1) samples a
tick: 5600 callbacks a second for 8 robots at 100 Hz, most of what one process serving all
of them (``run_scenario.py --single-process``) has to do. Simulators in one process
therefore register here under the resolved name of their ground-truth topic; a simulator
whose other robot is registered reads that robot's true position from its core at each
physics tick instead of taking its messages (the subscription is dropped when the other
registers). In separate processes nothing is registered and the topics are used, as before.
``sim/ground_truth`` is published either way, for every other reader.

No ROS import: the node gives its resolved topic names, its simulator core and callbacks.
"""

from __future__ import annotations

import threading
from typing import Any, Callable

__all__ = ['PeerRegistry', 'REGISTRY']


class PeerRegistry:
    """Simulator cores of this process by ground-truth topic, and who waits for whom."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._cores: dict[str, Any] = {}
        self._waiting: dict[str, list[Callable[[Any], None]]] = {}

    def register(self, topic: str, core: Any) -> None:
        """Make ``core`` (a Simulator) the robot of ``topic``; tell those waiting for it."""
        with self._lock:
            self._cores[topic] = core
            waiting = self._waiting.pop(topic, [])
        for found in waiting:
            found(core)

    def unregister(self, topic: str, core: Any) -> None:
        """Forget ``topic`` if ``core`` is its robot (a node being destroyed)."""
        with self._lock:
            if self._cores.get(topic) is core:
                del self._cores[topic]

    def find(self, topic: str, found: Callable[[Any], None]) -> bool:
        """Return True if ``topic``'s core is here; else call ``found(core)`` when it comes."""
        with self._lock:
            core = self._cores.get(topic)
            if core is None:
                self._waiting.setdefault(topic, []).append(found)
                return False
        found(core)
        return True

    def forget(self, found: Callable[[Any], None]) -> None:
        """Drop a ``found`` callback that still waits (its node is being destroyed)."""
        with self._lock:
            for callbacks in self._waiting.values():
                if found in callbacks:
                    callbacks.remove(found)


#: The registry of this process.
REGISTRY = PeerRegistry()
