"""The known answer for the critic: learning on the linearised error dynamics (issue 13).

On ``eps' = A eps + B s`` (``critic.linearised_error_dynamics``) with a quadratic cost the
value of the game of ``policy.py`` is ``eps^T P eps`` with P the solution of the game Riccati
equation (``policy.game_riccati``, ``critic.game_weights``). :func:`run_linear_learning` runs
the event-triggered loop there with the same :class:`~wmr_etc_controller.learning.EventLearner`
and trigger as the controller, so its weights can be compared with W* (test_learning.py,
test/bench/bench_learning.py).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np
import numpy.typing as npt
import scipy.linalg

from wmr_etc_controller.critic import Basis, linearised_error_dynamics
from wmr_etc_controller.learning import EventLearner, LearningStats, ProbingSignal
from wmr_etc_controller.policy import TriggerRule

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass
class LinearLearningRun:
    """Result of :func:`run_linear_learning`.

    Attributes
    ----------
    weights : ndarray, shape (n_checkpoints, l_N)
        W at the end of each episode.
    costs : ndarray, shape (n_episodes,)
        ``int (eps^T Q eps + s^T R s) dt`` of what was applied, per episode.
    events : int
        Events over the run.
    stats : LearningStats
    """

    weights: FloatArray
    costs: FloatArray
    events: int
    stats: LearningStats


def run_linear_learning(learner: EventLearner | None, w_init: npt.ArrayLike, v_d: float,
                        w_d: float, q: Sequence[float], r: npt.ArrayLike,
                        eps0: npt.ArrayLike, episodes: int, episode_time: float,
                        dt: float = 0.01, trigger: TriggerRule | None = None,
                        probing: ProbingSignal | None = None,
                        state_weight: npt.ArrayLike | None = None) -> LinearLearningRun:
    """Learn on the linearised error dynamics, where the answer is the game Riccati solution.

    ``eps' = A eps + B s`` (``critic.linearised_error_dynamics``), integrated exactly with
    the held input over each tick; every episode restarts from ``eps0``. The policy is
    ``u = -R^-1 B^T grad V / 2`` of the current weights, held between events of ``trigger``
    (None: every tick), plus ``probing`` at events. With ``learner`` None the weights stay.
    The episode cost is ``int (eps^T S eps + s^T R s) dt`` with ``S = state_weight``
    (default ``diag(q)``).

    Returns
    -------
    LinearLearningRun
    """
    a_mat, b_mat = linearised_error_dynamics(v_d, w_d)
    big = np.zeros((5, 5))
    big[:3, :3], big[:3, 3:] = a_mat, b_mat
    phi = scipy.linalg.expm(big * dt)
    ad, bd = phi[:3, :3], phi[:3, 3:]
    basis = learner.basis if learner is not None else Basis('quadratic')
    w = [float(x) for x in np.asarray(w_init, dtype=float).ravel()]
    r = np.asarray(r, dtype=float).reshape(2)
    s_mat = np.diag(np.asarray(q, dtype=float)) if state_weight is None else np.asarray(
        state_weight, dtype=float)
    n_ticks = int(round(episode_time / dt))
    weights, costs, events = [], [], 0
    for k in range(episodes):
        x = np.asarray(eps0, dtype=float).copy()
        if learner is not None:
            learner.cancel()
        held: FloatArray | None = None
        t_k = 0.0
        cost = 0.0
        for i in range(n_ticks + 1):
            t = k * episode_time + i * dt
            p = basis.quadratic_form(w)
            u_now = -(b_mat.T @ (2.0 * p @ x)) / r
            fire = held is None or trigger is None
            if not fire:
                assert held is not None and trigger is not None
                g = b_mat.T @ (2.0 * p @ x)
                reason = trigger.check(float(np.sum((held - u_now) ** 2)),
                                       trigger.threshold_sq(float(g[0]), float(g[1])),
                                       t - t_k + 1e-9)
                fire = reason is not None
            if learner is not None and held is not None:
                learner.sample(t, x[0], x[1], x[2], x[1], x[2], 1.0, 1.0, held[0], held[1])
            if fire and i < n_ticks:
                if learner is not None and held is not None:
                    learner.event(w)
                    p = basis.quadratic_form(w)
                    u_now = -(b_mat.T @ (2.0 * p @ x)) / r
                held = u_now.copy()
                if probing is not None:
                    held += np.array(probing(t))
                if learner is not None:
                    learner.start(t, x[0], x[1], x[2], x[1], x[2], 1.0, 1.0, held[0], held[1])
                t_k = t
                events += 1
            if i == n_ticks:
                break
            assert held is not None
            cost += dt * float(x @ s_mat @ x + r @ (held * held))
            x = ad @ x + bd @ held
        weights.append(list(w))
        costs.append(cost)
    return LinearLearningRun(np.array(weights), np.array(costs), events,
                             learner.stats if learner is not None else LearningStats())
