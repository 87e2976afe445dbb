"""Independent oracles for the planner's tests: eq. (1) integrated by scipy's RK45.

The planner rolls its controls out through the closed-form arc (``wmr_common.unicycle``); these
helpers integrate the unicycle ODE ``x' = v cos(theta), y' = v sin(theta), theta' = omega``
numerically under the same piecewise-constant controls, so a wrong arc formula, a wrong time
step or a shifted control would show up as a gap.
"""

import numpy as np
from scipy.integrate import solve_ivp


def _unicycle(_t, z, v, omega):
    return [v * np.cos(z[2]), v * np.sin(z[2]), omega]


def rk45_states(t, state0, controls, samples=8):
    """States at the nodes ``t`` and ``samples`` points per interval, by RK45.

    Returns
    -------
    nodes : ndarray, shape (N + 1, 3)
    dense : ndarray, shape (N * samples + 1, 3)
        Positions along the whole path (for clearance checks between nodes).
    """
    t = np.asarray(t, dtype=float)
    state = np.asarray(state0, dtype=float).copy()
    nodes = [state.copy()]
    dense = [state.copy()]
    for k, (v, omega) in enumerate(np.asarray(controls, dtype=float)):
        t_eval = np.linspace(t[k], t[k + 1], samples + 1)
        sol = solve_ivp(_unicycle, (t[k], t[k + 1]), state, args=(v, omega), method='RK45',
                        t_eval=t_eval, rtol=1e-10, atol=1e-12)
        assert sol.success, sol.message
        dense.extend(sol.y.T[1:])
        state = sol.y[:, -1].copy()
        nodes.append(state.copy())
    return np.array(nodes), np.array(dense)


def min_clearance(positions, obstacles, inflation):
    """Smallest ``|p - o_j| - (R_j + inflation)`` over the positions and obstacles [m]."""
    obs = np.array([(o.x, o.y, o.radius) for o in obstacles] if not isinstance(
        obstacles, np.ndarray) else obstacles, dtype=float).reshape(-1, 3)
    if obs.shape[0] == 0:
        return np.inf
    d = np.hypot(positions[:, None, 0] - obs[:, 0], positions[:, None, 1] - obs[:, 1])
    return float(np.min(d - obs[:, 2] - inflation))
