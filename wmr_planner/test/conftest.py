import pytest

from wmr_common.testing import rclpy_context, ros_domain  # noqa: F401


@pytest.fixture(scope='module', autouse=True)
def _one_blas_thread():
    """Run this directory's tests on one BLAS thread, as planner_node runs (planning.main).

    SLSQP's iterates depend on the BLAS thread count in the last digits, so the tests judge
    the configuration the node runs; and the matrices are small: a second thread only
    busy-waits (measured 2026-12-24 at load 15: one planner test 2.9 s of CPU on one
    thread, 17.2 s on two; wmr_planner's tests 89 s -> 44 s of CPU).
    """
    from wmr_planner.planning import limit_blas_threads

    limiter = limit_blas_threads(1)
    yield
    if limiter is not None:
        limiter.restore_original_limits()
