"""Obstacles that appear later (issue 25 item 2): the simulator core and the parameter."""

import math

import numpy as np
import pytest

from wmr_common.parameters import DOUBLE_ARRAY, ParameterError
from wmr_sim.settings import PARAMETERS, settings_from_parameters
from wmr_sim.simulator import Simulator, SimulatorConfig


def _sim():
    return Simulator(SimulatorConfig(dt=0.01, robot_radius=0.2,
                                     initial_state=(0.0, 0.0, 0.0)))


def test_an_obstacle_is_in_the_world_only_from_its_appear_time():
    sim = _sim()
    # Two obstacles on the robot: one there from the start, one appearing at t = 0.5 s.
    sim.set_obstacles([[0.0, 0.0, 0.3], [0.05, 0.0, 0.25]], time=0.0,
                      appear=[-math.inf, 0.5])
    assert sim.present().tolist() == [True, False]
    assert sim.next_appearance() == 0.5
    gaps = sim.gaps()
    assert gaps[0] < 0.0 and gaps[1] == math.inf
    onsets = [c for r in sim.advance(100) for c in r.collisions]
    # Oracle: the first contact at once, the second at the first step at or after 0.5 s.
    assert [round(c.time, 6) for c in onsets] == [0.01, 0.5]
    assert sim.present().all() and sim.next_appearance() is None
    assert np.all(sim.gaps() < 0.0)


def test_without_appear_times_everything_is_present_and_bad_times_are_refused():
    sim = _sim()
    sim.set_obstacles([[3.0, 0.0, 0.3]])
    assert sim.present().tolist() == [True] and sim.next_appearance() is None
    with pytest.raises(ValueError, match='appear must be 1 times'):
        sim.set_obstacles([[3.0, 0.0, 0.3]], appear=[1.0, 2.0])
    with pytest.raises(ValueError, match='appear must be 1 times'):
        sim.set_obstacles([[3.0, 0.0, 0.3]], appear=[float('nan')])


def _values(**changes):
    values = {spec.name: [] if spec.default == DOUBLE_ARRAY else spec.default
              for spec in PARAMETERS}
    values.update(changes)
    return values


def test_the_parameter_takes_one_time_per_obstacle():
    settings, _ = settings_from_parameters(_values(obstacles=[1.0, 0.0, 0.2, 2.0, 0.0, 0.2],
                                                   obstacle_appear_at=[-1.0, 3.0]))
    assert settings.obstacle_appear_at == (-1.0, 3.0)
    settings, _ = settings_from_parameters(_values(obstacles=[1.0, 0.0, 0.2]))
    assert settings.obstacle_appear_at == ()
    with pytest.raises(ParameterError, match='obstacle_appear_at.*one finite time per '
                                             r'obstacle \(1\), got 2'):
        settings_from_parameters(_values(obstacles=[1.0, 0.0, 0.2],
                                         obstacle_appear_at=[1.0, 2.0]))
