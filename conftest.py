"""Session-wide isolation for every test collected from the repository root.

Each test that starts nodes takes the ``ros_domain`` fixture (a leased ROS_DOMAIN_ID of its
own); as a safety net, the whole session also runs in a leased domain with localhost-only
discovery, so a test that forgets the fixture still never talks to another run or a network.

The whole session runs on one BLAS thread, as planner_node does: SLSQP's iterates depend on the
BLAS thread count in the last digits, and OpenBLAS starts one thread per core, so without this
a test's outcome would depend on the machine's core count (the suite and a lone run of one
test already differed once). The matrices are small; a second thread only busy-waits.
"""

import os

from hypothesis import settings

# pytest's importlib mode would otherwise register the source directories wmr_planner/,
# wmr_etc_controller/, ... (which hold the packages' test/ directories) as namespace packages
# of those names, shadowing the real (editable-installed) packages in the tests.
import wmr_bag  # noqa: F401
import wmr_bringup  # noqa: F401
import wmr_common  # noqa: F401
import wmr_etc_controller  # noqa: F401
import wmr_perception  # noqa: F401
import wmr_planner  # noqa: F401
import wmr_safety  # noqa: F401
import wmr_sim  # noqa: F401, I100
from wmr_common.ros_isolation import isolated_environ, lease_domain_id  # noqa: I100

# Property tests run on a loaded 2-core CI machine: no per-example deadline, a fixed budget.
settings.register_profile('ci', deadline=None, max_examples=40, derandomize=True)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'ci'))

_SESSION_LEASE = None
_BLAS_LIMIT = None


def pytest_configure(config):
    global _SESSION_LEASE, _BLAS_LIMIT
    from wmr_planner.planning import limit_blas_threads

    _BLAS_LIMIT = limit_blas_threads(1)
    _SESSION_LEASE = lease_domain_id()
    os.environ.update(isolated_environ(_SESSION_LEASE.domain_id))
    os.environ.pop('ROS_LOCALHOST_ONLY', None)


def pytest_unconfigure(config):
    if _SESSION_LEASE is not None:
        _SESSION_LEASE.release()
