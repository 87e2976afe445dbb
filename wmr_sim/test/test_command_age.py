"""The command timeout ages a stamped command by its stamp, as diff_drive_controller does."""

import pytest

from wmr_sim.simulator import Simulator, SimulatorConfig


# The timeout is checked before each step moves the robot: from t = 0.5 s - age.
@pytest.mark.parametrize('age, steps_to_brake', [(0.0, 51), (0.3, 21), (0.6, 1)])
def test_a_command_brakes_cmd_vel_timeout_after_its_stamp(age, steps_to_brake):
    sim = Simulator(SimulatorConfig(dt=0.01, command_timeout=0.5))
    sim.set_command(0.5, 0.0, age)
    for k in range(1, 60):
        result = sim.step()
        if result.timed_out:
            break
    assert k == steps_to_brake
    assert sim.velocity[0] == 0.0                 # braked to zero, as the base would


def test_an_expiring_zero_command_is_not_a_timeout():
    """A robot at rest after its last (zero) command is not braked again, nor reported."""
    sim = Simulator(SimulatorConfig(dt=0.01, command_timeout=0.5))
    sim.set_command(0.0, 0.0, 1.0)
    assert not any(sim.step().timed_out for _ in range(100))
    sim.set_command(0.2, 0.0)
    assert sum(sim.step().timed_out for _ in range(100)) == 1
