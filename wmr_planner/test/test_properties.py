"""Property tests over random obstacle layouts (hypothesis).

Along a straight reference, random circles (overlapping or not, on or off the line): when the
start is clear, the plan must keep eq. (9) everywhere (dense resampling) with controls in U_c
and be the exact roll-out of its controls; when the start is inside an inflated obstacle, or
the bounds exclude the reference speed, the planner must raise a clear error.
"""

import pathlib
import sys

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np

from wmr_common.unicycle import ActuatorLimits, CircleObstacle
from wmr_planner.errors import InfeasibleProblemError
from wmr_planner.planning import plan
from wmr_planner.reference import LineReference

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from planner_oracle import min_clearance, rk45_states  # noqa: E402, I100

R_ROBOT, MARGIN = 0.2, 0.1
REFERENCE = LineReference(duration=10.0, speed=0.5)  # 5 m along +x
NODES = 30

obstacle = st.builds(CircleObstacle,
                     x=st.floats(0.0, 4.5), y=st.floats(-0.8, 0.8), radius=st.floats(0.1, 0.5))
layouts = st.lists(obstacle, min_size=1, max_size=3)


def _start_clearance(obstacles):
    return min(np.hypot(o.x, o.y) - (o.radius + R_ROBOT + MARGIN) for o in obstacles)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layouts)
def test_random_layouts_are_solved_with_clearance_or_rejected(obstacles):
    if _start_clearance(obstacles) < 0.0:
        try:
            plan(REFERENCE, obstacles, nodes=NODES, robot_radius=R_ROBOT, margin=MARGIN)
        except InfeasibleProblemError as exc:
            assert 'inside obstacle' in str(exc)
            return
        raise AssertionError('a start inside an inflated obstacle must be rejected')
    result = plan(REFERENCE, obstacles, nodes=NODES, robot_radius=R_ROBOT, margin=MARGIN)
    traj = result.trajectory
    # Independent of the planner's arc formula: eq. (1) integrated by RK45 from (0, 0, 0).
    nodes, dense = rk45_states(traj.t, (0.0, 0.0, 0.0), traj.controls, samples=10)
    worst = min_clearance(dense[:, :2], obstacles, R_ROBOT + MARGIN)
    assert worst >= -1e-3, f'eq. (9) violated by {-worst:.4f} m for {obstacles}'
    assert ActuatorLimits().contains(traj.controls)
    np.testing.assert_allclose(traj.states, nodes, atol=1e-7)
    assert len(result.sides) == len(obstacles)


@settings(max_examples=8, deadline=None)
@given(v_max=st.floats(0.05, 0.49), v_min=st.floats(-0.5, 0.0))
def test_bounds_below_the_reference_speed_are_rejected(v_max, v_min):
    try:
        plan(REFERENCE, [CircleObstacle(2.5, 0.0, 0.3)], nodes=NODES,
             limits=ActuatorLimits(v_min, v_max, -1.5, 1.5))
    except InfeasibleProblemError as exc:
        assert 'exclude the reference speed' in str(exc)
        return
    raise AssertionError(f'v_max = {v_max} below the reference speed 0.5 must be rejected')
