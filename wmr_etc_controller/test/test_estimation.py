"""The shield's bias observer: a constant input bias is estimated, measurement noise filtered."""

import numpy as np
import pytest

from wmr_etc_controller.estimation import arc_scalar, BiasObserver


def test_observer_estimates_a_constant_yaw_bias_and_filters_noise():
    rng = np.random.default_rng(3)
    obs = BiasObserver(0.05, 0.05 ** 2 / 4)
    pose = (0.0, 0.0, 0.0)
    command = (0.5, 0.1)
    errors = []
    for k in range(1000):
        pose = arc_scalar(*pose, command[0] + 0.02, command[1] + 0.2, 0.01)
        meas = (pose[0] + rng.normal(0, 0.005), pose[1] + rng.normal(0, 0.005),
                pose[2] + rng.normal(0, 0.01))
        est = obs.update(0.01 * (k + 1), meas, command)
        if k > 500:
            errors.append(est[2] - pose[2])
    assert obs.bias_w == pytest.approx(0.2, abs=0.02)
    assert obs.bias_v == pytest.approx(0.02, abs=0.02)
    assert np.std(errors) < 0.5 * 0.01                   # heading noise at least halved
