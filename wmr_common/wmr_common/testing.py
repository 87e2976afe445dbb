"""pytest fixtures shared by the tests of the wmr packages (import them in a conftest.py).

``ros_domain`` leases a ROS_DOMAIN_ID of the test's own and confines ``os.environ`` to it and to
localhost discovery for the test's duration (subprocesses inherit it); ``rclpy_context`` gives
an initialised private rclpy Context in that domain, shut down after the test.
"""

from __future__ import annotations

import os
from typing import Iterator

import pytest

from wmr_common.ros_isolation import isolated_environ, lease_domain_id


@pytest.fixture
def ros_domain() -> Iterator[int]:
    """Lease a ROS domain id and export it, with localhost-only discovery, for one test."""
    saved = dict(os.environ)
    with lease_domain_id() as lease:
        os.environ.update(isolated_environ(lease.domain_id))
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        try:
            yield lease.domain_id
        finally:
            os.environ.clear()
            os.environ.update(saved)


@pytest.fixture
def rclpy_context(ros_domain: int) -> Iterator[object]:
    """Give an initialised private ``rclpy.Context`` in the test's own domain."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
