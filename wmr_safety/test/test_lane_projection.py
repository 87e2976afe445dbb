"""Issue 25 item 4: the filter's scalar lane projection is exactly LanePath.project.

Oracle: :meth:`wmr_common.lane.LanePath.project` itself (the numpy measurement of every
segment of the point's cell list, or of every segment), on a fresh lane each time. The
values must be the same floats (``==``), not close: the filter's rows are then those it
formed before.
"""

import math
import pathlib
import sys

import numpy as np
import pytest

from wmr_common.lane import LanePath
from wmr_safety import lane_projection
from wmr_safety.lane_projection import LaneProjection

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from lane_paths import arc, hairpin, traj as _traj  # noqa: E402, I100


PATHS = {
    'line': lambda: _traj([[0.5, 0.0]] * 40),
    'arc': arc,
    # Corners of 90 deg (turns on the spot: vertices where two segments meet at an angle).
    'polyline': lambda: _traj([[0.5, 0.0]] * 10 + [[0.0, 1.5708 / 0.4]] * 2 + [[0.5, 0.0]] * 10
                              + [[0.0, -1.5708 / 0.4]] * 2 + [[0.5, 0.0]] * 10),
    # Two legs 0.61 m apart: points between them are nearly (or exactly) tied.
    'hairpin': hairpin,
    # Out and back on the same line (a cusp): every point is tied between the two passes.
    'cusp': lambda: _traj([[0.5, 0.0]] * 10 + [[-0.5, 0.0]] * 10),
}


@pytest.mark.parametrize('name', sorted(PATHS))
def test_the_projection_is_lane_project_to_the_bit(name):
    """2,000 points per path, near it, on its vertices, at cell edges and far: equal floats.

    Catches a lower bound that prunes a nearer segment (a bound without the cell's half
    diagonal), the break taken at ``>=`` (an exact tie dropped: the cusp and the vertices),
    the tie broken by list order instead of the reference time or the other way round, a
    clamp of ``s`` in another order, the vertex branch's sign or its vertex (``j`` against
    ``j + 1``), and the fall-back beyond the cell's reach not taken.
    """
    rng = np.random.default_rng(2541)
    traj = PATHS[name]()
    reference = LanePath(traj)
    projection = LaneProjection(LanePath(traj))
    xy = reference.points
    t_end = float(traj.t[-1])
    fell_back = vertex = 0
    for case in range(2000):
        kind = case % 5
        if kind == 0:                            # on a vertex (exact ties of two segments)
            x, y = (float(c) for c in xy[rng.integers(len(xy))])
        elif kind == 1:                          # on a cell's edge
            x = math.floor(rng.uniform(-1.0, 4.0) * 10.0) / 10.0
            y = rng.uniform(-1.0, 2.0)
        elif kind == 2:                          # far: beyond the cell lists' reach
            x, y = rng.uniform(-3.0, 7.0), rng.uniform(-3.0, 4.0)
        else:                                    # near the path
            base = xy[rng.integers(len(xy))]
            x, y = (float(c) for c in base + rng.normal(0.0, 0.15, 2))
        time = float(rng.choice([rng.uniform(0.0, t_end), 0.0, t_end]))
        want = reference.fresh().project(x, y, time)
        got = projection.project(x, y, time)
        assert got == want, (case, x, y, time, got, want)
        fell_back += reference.nearest(x, y)[2] > 0.25
        j, s, _, _ = reference.nearest(x, y, time)
        vertex += not 0.0 < s < reference._len[j]
    assert fell_back > 50 and vertex > 100, (fell_back, vertex)


def test_a_forked_filter_projects_on_its_own_lane_copy():
    """The projection's hint is set on the lane it projects (LanePath.project does so)."""
    lane = LanePath(PATHS['line']())
    projection = LaneProjection(lane)
    copy = lane.fresh()
    other = projection.with_lane(copy)
    other.project(1.0, 0.1, 2.0)
    assert copy._hinted and not lane._hinted
    assert other.project(1.0, 0.1, 2.0) == lane.fresh().project(1.0, 0.1, 2.0)


def test_a_non_finite_point_is_refused_as_lane_project_refuses_it():
    """The same one-line error as LanePath.project, naming the point."""
    projection = LaneProjection(LanePath(PATHS['line']()))
    with pytest.raises(ValueError, match='non-finite'):
        projection.project(math.nan, 0.0, 0.0)


def test_the_cell_cache_starts_afresh_at_its_cap_with_the_same_values(monkeypatch):
    """Over the cap of cells kept the cache is cleared, and the projections stay exact."""
    monkeypatch.setattr(lane_projection, '_CELLS_KEPT', 3)
    rng = np.random.default_rng(2542)
    traj = PATHS['hairpin']()
    reference = LanePath(traj)
    projection = LaneProjection(LanePath(traj))
    for _ in range(300):
        x, y, time = rng.uniform(-0.5, 3.5), rng.uniform(-0.5, 1.2), rng.uniform(0.0, 15.0)
        assert projection.project(x, y, time) == reference.fresh().project(x, y, time)
        assert len(projection._cells) <= 3
