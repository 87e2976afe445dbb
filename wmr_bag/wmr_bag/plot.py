"""A Fig. 1-style figure of a run from its bag (matplotlib, Agg back end; no rclpy).

Panels: the plane (reference zeta_d, planned path zeta'_d, the robot's path, the obstacles
with their inflated radius R + r + epsilon of eq. (9), the lane of half-width r_hw around
zeta'_d of eq. (15), the events); heading, v and omega against the trajectory time with the
events marked; inter-event times; critic weights W (eq. 26) at the updates; tracking error.
"""

from __future__ import annotations

import os
import pathlib
from typing import Any

import numpy as np

from wmr_bag.summary import (RunData, summarize, tracking_errors,
                             tracking_window_end)


def _lane(run: RunData, half_width: float) -> tuple[np.ndarray, np.ndarray] | None:
    if run.trajectory is None:
        return None
    _, states = run.trajectory.dense(10)
    normal = np.column_stack([-np.sin(states[:, 2]), np.cos(states[:, 2])])
    return states[:, :2] + half_width * normal, states[:, :2] - half_width * normal


def plot_run(run: RunData, output: str | os.PathLike, lane_half_width: float | None = None,
             title: str | None = None, dpi: int = 120) -> dict[str, Any]:
    """Draw the figure of a run into a PNG file; return the summary it was drawn with."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot as plt
    from matplotlib.patches import Circle

    summary = summarize(run, lane_half_width)
    r_hw = summary['lane_half_width']
    t0 = run.t0
    fig = plt.figure(figsize=(12, 13))
    grid = fig.add_gridspec(4, 2, height_ratios=[1.6, 1, 1, 1], hspace=0.35, wspace=0.25,
                            top=0.95, bottom=0.04)
    ax = fig.add_subplot(grid[0, :])
    if run.reference_xy.size:
        ax.plot(run.reference_xy[:, 0], run.reference_xy[:, 1], 'k--', lw=1.0,
                label='reference $\\zeta_d$')
    if run.trajectory is not None:
        _, dense = run.trajectory.dense(10)
        ax.plot(dense[:, 0], dense[:, 1], 'C0-', lw=1.5, label="planned $\\zeta'_d$")
    elif run.plan_xy.size:
        ax.plot(run.plan_xy[:, 0], run.plan_xy[:, 1], 'C0-', lw=1.5, label='plan')
    if r_hw is not None:
        lane = _lane(run, r_hw)
        if lane is not None:
            for k, edge in enumerate(lane):
                ax.plot(edge[:, 0], edge[:, 1], color='C2', lw=0.8, alpha=0.8,
                        label=f'lane $r_{{hw}}$ = {r_hw:.3f} m' if k == 0 else None)
    path = run.truth if run.truth.size else run.odom
    if path.size:
        ax.plot(path[:, 0], path[:, 1], 'C3-', lw=1.2, label='robot')
    if run.odom.size and t0 is not None and run.event_time.size:
        at = np.interp(run.event_stamp, run.odom_t, run.odom[:, 0]), \
            np.interp(run.event_stamp, run.odom_t, run.odom[:, 1])
        ax.plot(at[0], at[1], 'k.', ms=3, label='events')
    for k, (x, y, radius) in enumerate(run.obstacles):
        ax.add_patch(Circle((x, y), radius, color='0.4', alpha=0.6,
                            label='obstacle $R$' if k == 0 else None))
        ax.add_patch(Circle((x, y), radius + run.robot_radius + run.margin, fill=False,
                            ls='--', color='0.3',
                            label='inflated $R + r + \\epsilon$' if k == 0 else None))
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.legend(loc='upper right', fontsize=8, ncol=2, framealpha=0.8)
    ax.grid(alpha=0.3)

    tau, error = tracking_errors(run)
    if t0 is not None:
        odom_tau = run.odom_t - t0
    else:
        odom_tau = run.odom_t - (run.odom_t[0] if run.odom_t.size else 0.0)
    planned_t = planned_states = None
    window = None  # time axes: the tracked trajectory with a margin, not the idle wait before
    if run.trajectory is not None:
        planned_t, planned_states = run.trajectory.dense(10)
        window = (-0.05 * run.trajectory.duration, 1.05 * run.trajectory.duration)
    panels = [
        (grid[1, 0], 'heading $\\theta$ [rad]', 2, None),
        (grid[1, 1], 'v [m/s]', None, 0),
        (grid[2, 0], '$\\omega$ [rad/s]', None, 1),
    ]
    for cell, label, state_index, control_index in panels:
        axis = fig.add_subplot(cell)
        if state_index is not None:
            if run.odom.size:
                axis.plot(odom_tau, np.unwrap(run.odom[:, 2]), 'C3-', lw=1.0, label='robot')
            if planned_states is not None:
                axis.plot(planned_t, np.unwrap(planned_states[:, 2]), 'C0--', lw=1.0,
                          label='planned')
        else:
            if run.odom.size:
                axis.plot(odom_tau, run.odom_u[:, control_index], 'C3-', lw=0.8,
                          label='robot (odometry)')
            if run.trajectory is not None:
                axis.step(run.trajectory.t[:-1], run.trajectory.controls[:, control_index],
                          'C0--', where='post', lw=1.0, label='planned')
            if run.event_time.size:
                axis.step(run.event_time, run.event_u[:, control_index], 'k-', where='post',
                          lw=1.0, label='command (events)')
        for time in run.event_time:
            axis.axvline(time, color='0.6', lw=0.3, alpha=0.5)
        if window is not None:
            axis.set_xlim(*window)
        axis.set_xlabel('t [s]')
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7, loc='best')

    axis = fig.add_subplot(grid[2, 1])
    if run.event_time.size > 1:
        axis.stem(run.event_time[1:], run.event_dt[1:], basefmt=' ', markerfmt='C1.')
    axis.set_xlabel('event time $t_k$ [s]')
    axis.set_ylabel('inter-event time [s]')
    axis.grid(alpha=0.3)

    axis = fig.add_subplot(grid[3, 0])
    if run.critic_weights:
        width = max(len(w) for w in run.critic_weights)
        weights = np.full((len(run.critic_weights), width), np.nan)
        for k, w in enumerate(run.critic_weights):
            weights[k, :len(w)] = w
        x = run.critic_stamp - t0 if t0 is not None else run.critic_index
        for j in range(width):
            axis.plot(x, weights[:, j], '.-', lw=0.8, ms=2, label=f'$W_{j}$')
        axis.legend(fontsize=6, ncol=3, loc='best')
    axis.set_xlabel('t [s]')
    axis.set_ylabel('critic weights W')
    axis.grid(alpha=0.3)

    axis = fig.add_subplot(grid[3, 1])
    if tau.size:
        axis.plot(tau, np.hypot(error[:, 0], error[:, 1]), 'C3-', lw=1.0,
                  label='$|e_p|$ [m]')
        axis.plot(tau, np.abs(error[:, 2]), 'C4-', lw=0.8, label='$|e_\\theta|$ [rad]')
        axis.legend(fontsize=7)
    axis.set_xlabel('t [s]')
    axis.set_ylabel('tracking error')
    axis.grid(alpha=0.3)

    end = tracking_window_end(run)
    head = title or 'run'
    if summary['ticks']:
        head += (f"  -  {summary['events']} events / {summary['ticks']} ticks "
                 f"(reduction {100 * summary['update_reduction']:.1f} %), RMS error "
                 f"{summary['rms_tracking_error']:.3f} m")
    if end is not None:
        head += f', T = {end:.2f} s'
    fig.suptitle(head, fontsize=11)
    output = pathlib.Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=dpi, bbox_inches='tight')
    plt.close(fig)
    return summary
