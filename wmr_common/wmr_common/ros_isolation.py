"""Keep ROS 2 discovery to this machine and to a domain of one's own.

DDS discovery crosses processes on one machine, so two test runs (or a test run and a demo) in
the same ROS_DOMAIN_ID would see each other's topics. Tests and the bringup scripts lease a
domain id from a pool with an exclusive file lock, so cooperating runs never share one, and set
localhost-only discovery so nothing is announced on a network.

No rclpy here: this only manipulates environment dictionaries and lock files.
"""

from __future__ import annotations

import fcntl
import os
import pathlib
import random
import tempfile
from typing import Mapping, MutableMapping

# Domain ids usable with Fast DDS's default port mapping on Linux are 0..101 and 215..232.
# 0 is everybody's default, so the pool starts at 1.
DOMAIN_POOL = tuple(range(1, 102)) + tuple(range(215, 233))
LOCK_DIR = pathlib.Path(tempfile.gettempdir()) / 'wmr_ros_domains'


class DomainLease:
    """An exclusively held ROS_DOMAIN_ID; released by :meth:`release` or on exit of ``with``."""

    def __init__(self, domain_id: int, lock_file: int | None) -> None:
        self.domain_id = domain_id
        self._fd = lock_file

    def release(self) -> None:
        """Give the domain id back to the pool (idempotent)."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> 'DomainLease':
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __repr__(self) -> str:
        return f'DomainLease(domain_id={self.domain_id})'


def lease_domain_id(rng: random.Random | None = None) -> DomainLease:
    """Lease a free domain id from :data:`DOMAIN_POOL`, trying ids in random order.

    The lease is a ``flock`` on ``LOCK_DIR/<id>.lock``; it ends when released or when the
    process dies, so a crashed run never keeps an id.

    Raises
    ------
    RuntimeError
        When every id of the pool is held by another process.
    """
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    ids = list(DOMAIN_POOL)
    (rng or random.Random()).shuffle(ids)
    for domain_id in ids:
        fd = os.open(LOCK_DIR / f'{domain_id}.lock', os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        return DomainLease(domain_id, fd)
    raise RuntimeError(f'all {len(ids)} ROS domain ids in the pool are in use '
                       f'(locks in {LOCK_DIR})')


def isolated_environ(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Return a copy of ``base`` (default ``os.environ``) confined to ``domain_id``, localhost.

    Sets ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and an empty
    ``ROS_STATIC_PEERS``; drops the deprecated ``ROS_LOCALHOST_ONLY`` (Jazzy warns on it).
    """
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(int(domain_id))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_STATIC_PEERS'] = ''
    env.pop('ROS_LOCALHOST_ONLY', None)
    return env


def script_environ(env: MutableMapping[str, str]) -> tuple[int, DomainLease | None]:
    """Prepare ``env`` in place for a script that starts nodes; return (domain id, lease).

    A ``ROS_DOMAIN_ID`` already set is honoured (no lease). Otherwise a free id is leased so
    that parallel runs never talk to each other; keep the lease for the life of the run.
    Discovery is localhost-only unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is already set.
    """
    lease = None
    value = env.get('ROS_DOMAIN_ID', '').strip()
    if value:
        try:
            domain_id = int(value)
        except ValueError:
            raise ValueError(f'ROS_DOMAIN_ID must be an integer, got {value!r}') from None
        if not 0 <= domain_id <= 232:
            raise ValueError(f'ROS_DOMAIN_ID must be in 0..232, got {domain_id}')
    else:
        lease = lease_domain_id()
        domain_id = lease.domain_id
        env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST':
        env.pop('ROS_LOCALHOST_ONLY', None)
    return domain_id, lease
