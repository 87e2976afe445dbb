"""Fig. 1-style figures of runs from their bag (matplotlib, Agg back end; no rclpy).

:func:`plot_run` draws one robot: the plane (reference zeta_d, the robot's path, the planned
path zeta'_d dashed on top of it, the obstacles with their inflated radius R + r + epsilon of
eq. (9), the lane of half-width r_hw around zeta'_d of eq. (15), the events); heading, v and
omega against the trajectory time with the events marked; inter-event times; critic weights
W (eq. 26) at the updates; h_cbf (eq. 15) at the events; the position error [mm] and the
heading error [rad] on axes of their own. :func:`plot_runs` draws several robots of one bag:
one plane with every robot, then one row of panels per robot.

With the run's scans (:func:`wmr_bag.scan_returns.load_scans`, issue 25) the plane also shows
the LiDAR returns of up to :data:`wmr_bag.scan_returns.MAX_SCANS` scans evenly spaced over the
run, in the planning frame (placed with the robot's pose at each scan's stamp and the static
transform of the sensor), the obstacles the tracker perceived (``wmr/perceived_obstacles``) at
those scans and in its last message, and the moving obstacles where they were at those scans.

The plane is fitted to the data (paths, lane, and the obstacles near them), at equal scale;
legends sit outside the plane, so they never cover a path.
"""

from __future__ import annotations

import os
import pathlib
from typing import Any, Sequence

import numpy as np

from wmr_bag.scan_returns import overlay, ScanData, select
from wmr_bag.summary import (all_obstacles, RunData, summarize, tracking_errors,
                             tracking_window_end)

#: Margin around the data in the plane [fraction of the larger extent].
MAP_MARGIN = 0.08


def _lane(run: RunData, half_width: float) -> tuple[np.ndarray, np.ndarray] | None:
    if run.trajectory is None:
        return None
    _, states = run.trajectory.dense(10)
    normal = np.column_stack([-np.sin(states[:, 2]), np.cos(states[:, 2])])
    return states[:, :2] + half_width * normal, states[:, :2] - half_width * normal


def _robot_path(run: RunData) -> np.ndarray:
    return run.truth if run.truth.size else run.odom


def _mm(value: float | None) -> str:
    return 'n/a' if value is None else f'{1000.0 * value:.1f} mm'


def _headline(summary: dict[str, Any]) -> str:
    if not summary['ticks']:
        return 'no tracking data'
    return (f"{summary['events']} events / {summary['ticks']} ticks (reduction "
            f"{100 * summary['update_reduction']:.1f} %), RMS error "
            f"{_mm(summary['rms_tracking_error'])}")


def fit_limits(runs: Sequence[RunData], lanes: Sequence[float | None] = ()
               ) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """Return (x, y) limits [m] that hold every path and lane, and the obstacles near them.

    An obstacle counts when its inflated disc reaches into the paths' box grown by half its
    size (an obstacle far from every path does not stretch the plane). None without data.
    """
    points = []
    for k, run in enumerate(runs):
        for xy in (_robot_path(run)[:, :2], run.reference_xy, run.plan_xy):
            if xy.size:
                points.append(xy[:, :2])
        if run.trajectory is not None:
            points.append(run.trajectory.dense(10)[1][:, :2])
            r_hw = lanes[k] if k < len(lanes) else None
            lane = _lane(run, r_hw) if r_hw is not None else None
            if lane is not None:
                points.extend(lane)
    if not points:
        return None
    data = np.vstack(points)
    low, high = data.min(axis=0), data.max(axis=0)
    grow = 0.5 * max(float(np.max(high - low)), 0.5)
    near_low, near_high = low - grow, high + grow
    for run in runs:
        for x, y, radius in run.obstacles:
            reach = radius + run.robot_radius + run.margin
            centre = np.array([x, y])
            if np.all(centre + reach >= near_low) and np.all(centre - reach <= near_high):
                low = np.minimum(low, centre - reach)
                high = np.maximum(high, centre + reach)
    pad = MAP_MARGIN * max(float(np.max(high - low)), 0.5)
    return (float(low[0] - pad), float(high[0] + pad)), (float(low[1] - pad),
                                                         float(high[1] + pad))


def _plane_height(runs: Sequence[RunData], lanes: Sequence[float | None], width: float,
                  low: float, high: float) -> float:
    """Height ratio of the plane's row for its data's aspect, the row being ``width`` wide."""
    limits = fit_limits(runs, lanes)
    if limits is None:
        return low
    (x0, x1), (y0, y1) = limits
    return float(np.clip(width * (y1 - y0) / max(x1 - x0, 1e-9), low, high))


def _moving_at(run: RunData, stamp: float) -> list[tuple[float, float, float]]:
    """Return the moving obstacles in force at ``stamp``, ``(x, y, R)`` where they were then."""
    rows = run.obstacle_periods
    if rows is None:
        rows = np.column_stack([run.moving_obstacles, np.full((len(run.moving_obstacles), 2),
                                                              [-np.inf, np.inf])])
    found = set()
    for x, y, radius, vx, vy, s, start, end in np.asarray(rows, dtype=float).reshape(-1, 8):
        if (vx or vy) and start <= stamp < end:
            found.add((round(x + vx * (stamp - s), 4), round(y + vy * (stamp - s), 4),
                       round(radius, 4)))
    return sorted(found)


def _draw_scans(ax: Any, run: RunData, scans: ScanData, tag: str) -> None:
    """Draw a few scans' returns, the perceived obstacles then and last, moving ones then."""
    from matplotlib.patches import Circle
    picks = select(scans)
    points = overlay(scans, picks)
    if points.size:
        ax.scatter(points[:, 0], points[:, 1], s=5, color='C1', alpha=0.7, linewidths=0,
                   zorder=6, label=(f'{tag}LiDAR returns: {len(picks)} of {scans.scans} scans, '
                                    f'{len(points)} points'))
    labels = {'moving': f'{tag}moving obstacle at those scans',
              'perceived': f'{tag}perceived (wmr/perceived_obstacles) at those scans'}
    for k in picks:
        stamp = float(scans.stamps[k])
        for x, y, radius in _moving_at(run, stamp):
            ax.add_patch(Circle((x, y), radius, fill=False, color='0.35', lw=0.7, alpha=0.5,
                                zorder=2, label=labels.pop('moving', None)))
        for x, y, radius, _, _ in scans.perceived_at(stamp):
            ax.add_patch(Circle((x, y), radius, fill=False, ls=':', color='C4', lw=0.9,
                                alpha=0.7, zorder=5, label=labels.pop('perceived', None)))
    if scans.perceived:
        stamp, last = scans.perceived[-1]
        when = stamp - run.t0 if run.t0 is not None else stamp
        for j, (x, y, radius, _, _) in enumerate(last):
            ax.add_patch(Circle((x, y), radius, fill=False, color='C4', lw=1.6, zorder=5,
                                label=(f'{tag}perceived, last ({len(last)} at t = '
                                       f'{when:.1f} s)' if j == 0 else None)))


def _draw_plane(ax: Any, runs: Sequence[RunData], lanes: Sequence[float | None],
                names: Sequence[str], scans: Sequence[ScanData | None] = ()) -> None:
    from matplotlib.patches import Circle
    several = len(runs) > 1
    drawn_obstacles: set[tuple[float, float, float]] = set()
    for k, run in enumerate(runs):
        tag = f'{names[k]}: ' if several else ''
        colour = f'C{k}' if several else 'C3'
        if run.reference_xy.size:
            ax.plot(run.reference_xy[:, 0], run.reference_xy[:, 1], ':', color='0.35',
                    lw=1.0, zorder=2, label='reference $\\zeta_d$' if k == 0 else None)
        r_hw = lanes[k]
        lane = _lane(run, r_hw) if r_hw is not None else None
        if lane is not None:
            for j, edge in enumerate(lane):
                ax.plot(edge[:, 0], edge[:, 1], color='C2', lw=0.8, alpha=0.7, zorder=1,
                        label=(f'{tag}lane $r_{{hw}}$ = {r_hw:.3f} m' if j == 0 else None))
        path = _robot_path(run)
        if path.size:
            ax.plot(path[:, 0], path[:, 1], '-', color=colour, lw=2.2, alpha=0.85, zorder=3,
                    label=f'{tag}robot' if several else 'robot')
        if run.odom.size and run.t0 is not None and run.event_time.size:
            ax.plot(np.interp(run.event_stamp, run.odom_t, run.odom[:, 0]),
                    np.interp(run.event_stamp, run.odom_t, run.odom[:, 1]), 'k.', ms=3,
                    zorder=5, label='events' if k == 0 else None)
        # The planned path on top of the robot's, dashed, so both stay visible.
        if run.trajectory is not None:
            _, dense = run.trajectory.dense(10)
            ax.plot(dense[:, 0], dense[:, 1], '--', color='C0' if not several else 'k',
                    lw=1.2, zorder=4, label="planned $\\zeta'_d$" if k == 0 else None)
        elif run.plan_xy.size:
            ax.plot(run.plan_xy[:, 0], run.plan_xy[:, 1], '--', color='C0', lw=1.2, zorder=4,
                    label='plan' if k == 0 else None)
        for x, y, radius in all_obstacles(run):       # the plan's and any others (issue 11)
            key = (round(float(x), 6), round(float(y), 6), round(float(radius), 6))
            if key in drawn_obstacles:
                continue
            first = not drawn_obstacles
            drawn_obstacles.add(key)
            ax.add_patch(Circle((x, y), radius, color='0.4', alpha=0.6, zorder=1,
                                label='obstacle $R$' if first else None))
            ax.add_patch(Circle((x, y), radius + run.robot_radius + run.margin, fill=False,
                                ls='--', color='0.3', zorder=1,
                                label='inflated $R + r + \\epsilon$' if first else None))
        scan = scans[k] if k < len(scans) else None
        if scan is not None:
            _draw_scans(ax, run, scan, tag)
    limits = fit_limits(runs, lanes)
    if limits is not None:
        ax.set_xlim(*limits[0])
        ax.set_ylim(*limits[1])
    ax.set_aspect('equal', adjustable='box')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.grid(alpha=0.3)
    ax.legend(loc='upper left', bbox_to_anchor=(1.02, 1.0), fontsize=8, framealpha=0.9,
              borderaxespad=0.0)


def _time_axes(run: RunData) -> tuple[np.ndarray, tuple[float, float] | None]:
    t0 = run.t0
    if t0 is not None:
        odom_tau = run.odom_t - t0
    else:
        odom_tau = run.odom_t - (run.odom_t[0] if run.odom_t.size else 0.0)
    window = None  # the tracked trajectory with a margin, not the idle wait before it
    if run.trajectory is not None:
        window = (-0.05 * run.trajectory.duration, 1.05 * run.trajectory.duration)
    return odom_tau, window


def _finish_axis(axis: Any, ylabel: str, window: tuple[float, float] | None,
                 xlabel: str = 't [s]', legend: bool = True) -> None:
    if window is not None:
        axis.set_xlim(*window)
    axis.set_xlabel(xlabel)
    axis.set_ylabel(ylabel)
    axis.grid(alpha=0.3)
    if legend and axis.get_legend_handles_labels()[0]:
        axis.legend(fontsize=7, loc='best')


def _state_panel(axis: Any, run: RunData, odom_tau: np.ndarray) -> None:
    if run.odom.size:
        axis.plot(odom_tau, np.unwrap(run.odom[:, 2]), 'C3-', lw=1.6, alpha=0.85,
                  label='robot')
    if run.trajectory is not None:
        planned_t, planned = run.trajectory.dense(10)
        axis.plot(planned_t, np.unwrap(planned[:, 2]), 'C0--', lw=1.0, label='planned')


def _control_panel(axis: Any, run: RunData, odom_tau: np.ndarray, index: int) -> None:
    if run.odom.size:
        axis.plot(odom_tau, run.odom_u[:, index], 'C3-', lw=0.8, label='robot (odometry)')
    if run.trajectory is not None:
        axis.step(run.trajectory.t[:-1], run.trajectory.controls[:, index], 'C0--',
                  where='post', lw=1.0, label='planned')
    if run.event_time.size:
        axis.step(run.event_time, run.event_u[:, index], 'k-', where='post', lw=1.0,
                  label='command (events)')


def _event_lines(axis: Any, run: RunData) -> None:
    # One collection of full-height lines (x in data, y in axes coordinates), not one artist
    # per event: a chattering run has thousands of events.
    if run.event_time.size:
        axis.vlines(run.event_time, 0.0, 1.0, transform=axis.get_xaxis_transform(),
                    colors='0.6', lw=0.3, alpha=0.5)


def _inter_event_panel(axis: Any, run: RunData) -> None:
    if run.event_time.size > 1:
        axis.stem(run.event_time[1:], run.event_dt[1:], basefmt=' ', markerfmt='C1.')


def _critic_panel(axis: Any, run: RunData) -> None:
    if not run.critic_weights:
        return
    width = max(len(w) for w in run.critic_weights)
    weights = np.full((len(run.critic_weights), width), np.nan)
    for k, w in enumerate(run.critic_weights):
        weights[k, :len(w)] = w
    t0 = run.t0
    x = run.critic_stamp - t0 if t0 is not None else run.critic_index
    for j in range(width):
        axis.plot(x, weights[:, j], '.-', lw=0.8, ms=2, label=f'$W_{j}$')


def _error_panels(position_axis: Any, heading_axis: Any, run: RunData,
                  summary: dict[str, Any]) -> None:
    tau, error = tracking_errors(run)
    if tau.size:
        position_axis.plot(tau, 1000.0 * np.hypot(error[:, 0], error[:, 1]), 'C3-', lw=1.0)
        heading_axis.plot(tau, error[:, 2], 'C4-', lw=1.0)
        heading_axis.axhline(0.0, color='0.5', lw=0.5)
    position_axis.set_title(f"position error, RMS {_mm(summary['rms_tracking_error'])}",
                            fontsize=9)
    heading = summary['rms_heading_error']
    heading_axis.set_title('heading error, RMS '
                           + ('n/a' if heading is None else f'{heading:.4f} rad'), fontsize=9)


def _h_cbf_panel(axis: Any, run: RunData, r_hw: float | None) -> None:
    if run.event_time.size:
        axis.plot(run.event_time, run.event_h, 'C2.-', lw=0.8, ms=3, label='$h_{cbf}$')
        axis.axhline(0.0, color='C3', lw=0.8, label='lane edge')
        if r_hw is not None:
            axis.axhline(r_hw, color='0.5', lw=0.6, ls=':', label='$r_{hw}$')


def _save(fig: Any, output: str | os.PathLike, dpi: int) -> None:
    from matplotlib import pyplot as plt
    output = pathlib.Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    # The tight box (the plane's legend sits right of it) from the text extents alone:
    # savefig(bbox_inches='tight') draws and encodes the whole figure twice for it.
    box = fig.get_tightbbox(fig.canvas.get_renderer()).padded(0.1)
    fig.savefig(output, dpi=dpi, bbox_inches=box)
    plt.close(fig)


def _pyplot() -> Any:
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot as plt
    return plt


def plot_run(run: RunData, output: str | os.PathLike, lane_half_width: float | None = None,
             title: str | None = None, dpi: int = 120, scans: ScanData | None = None
             ) -> dict[str, Any]:
    """Draw the figure of one run into a PNG file; return the summary it was drawn with.

    ``scans``: the run's LiDAR returns and perceived obstacles, drawn in the plane.
    """
    plt = _pyplot()
    summary = summarize(run, lane_half_width)
    r_hw = summary['lane_half_width']
    plane = _plane_height([run], [r_hw], 3.0, 1.2, 3.2)
    fig = plt.figure(figsize=(12, 12.5 + 2.5 * plane))
    grid = fig.add_gridspec(5, 2, height_ratios=[plane, 1, 1, 1, 1], hspace=0.45,
                            wspace=0.25, top=0.95, bottom=0.04)
    _draw_plane(fig.add_subplot(grid[0, :]), [run], [r_hw], [run.namespace or 'robot'],
                [scans])
    odom_tau, window = _time_axes(run)

    axis = fig.add_subplot(grid[1, 0])
    _state_panel(axis, run, odom_tau)
    _event_lines(axis, run)
    _finish_axis(axis, 'heading $\\theta$ [rad]', window)
    for cell, label, index in ((grid[1, 1], 'v [m/s]', 0), (grid[2, 0], '$\\omega$ [rad/s]', 1)):
        axis = fig.add_subplot(cell)
        _control_panel(axis, run, odom_tau, index)
        _event_lines(axis, run)
        _finish_axis(axis, label, window)
    axis = fig.add_subplot(grid[2, 1])
    _inter_event_panel(axis, run)
    _finish_axis(axis, 'inter-event time [s]', window, xlabel='event time $t_k$ [s]')
    axis = fig.add_subplot(grid[3, 0])
    _critic_panel(axis, run)
    _finish_axis(axis, 'critic weights W', window)
    axis = fig.add_subplot(grid[3, 1])
    _h_cbf_panel(axis, run, r_hw)
    _finish_axis(axis, '$h_{cbf}$ at events [m]', window, xlabel='event time $t_k$ [s]')
    position, heading = fig.add_subplot(grid[4, 0]), fig.add_subplot(grid[4, 1])
    _error_panels(position, heading, run, summary)
    _finish_axis(position, 'position error $|e_p|$ [mm]', window, legend=False)
    _finish_axis(heading, 'heading error $e_\\theta$ [rad]', window, legend=False)

    end = tracking_window_end(run)
    head = (title or 'run') + '  -  ' + _headline(summary)
    if end is not None:
        head += f', T = {end:.2f} s'
    fig.suptitle(head, fontsize=11)
    _save(fig, output, dpi)
    return summary


def plot_runs(runs: Sequence[RunData], output: str | os.PathLike,
              lane_half_widths: Sequence[float | None] | None = None,
              title: str | None = None, dpi: int = 110,
              scans: Sequence[ScanData | None] = ()) -> dict[str, dict[str, Any]]:
    """Draw several robots of one bag: one plane with all, then a row of panels per robot.

    Each row: position error [mm], heading error [rad], commands at the events, inter-event
    times. ``scans``: each run's LiDAR returns (or None), drawn in the plane. Returns the
    summary of each run, by namespace.
    """
    if not runs:
        raise ValueError('plot_runs needs at least one run')
    plt = _pyplot()
    widths = list(lane_half_widths) if lane_half_widths is not None else [None] * len(runs)
    summaries = [summarize(run, width) for run, width in zip(runs, widths)]
    names = [run.namespace.strip('/') or 'robot' for run in runs]
    plane = _plane_height(runs, [s['lane_half_width'] for s in summaries], 3.0, 1.2, 3.2)
    fig = plt.figure(figsize=(16, 3.2 * (plane + len(runs))))
    grid = fig.add_gridspec(1 + len(runs), 4, height_ratios=[plane] + [1] * len(runs),
                            hspace=0.45, wspace=0.4, top=0.95, bottom=0.03)
    _draw_plane(fig.add_subplot(grid[0, :]), runs,
                [s['lane_half_width'] for s in summaries], names, scans)
    for row, (run, summary, name) in enumerate(zip(runs, summaries, names), start=1):
        _, window = _time_axes(run)
        position, heading = fig.add_subplot(grid[row, 0]), fig.add_subplot(grid[row, 1])
        _error_panels(position, heading, run, summary)
        position.set_title(f'{name}: ' + position.get_title(), fontsize=9)
        _finish_axis(position, '$|e_p|$ [mm]', window, legend=False)
        _finish_axis(heading, '$e_\\theta$ [rad]', window, legend=False)
        axis = fig.add_subplot(grid[row, 2])
        if run.event_time.size:
            axis.step(run.event_time, run.event_u[:, 0], 'k-', where='post', lw=1.0,
                      label='v [m/s]')
            axis.step(run.event_time, run.event_u[:, 1], 'C1-', where='post', lw=1.0,
                      label='$\\omega$ [rad/s]')
        axis.set_title(f'{name}: commands at events', fontsize=9)
        _finish_axis(axis, 'command', window)
        axis = fig.add_subplot(grid[row, 3])
        _inter_event_panel(axis, run)
        axis.set_title(f'{name}: ' + _headline(summary), fontsize=8)
        _finish_axis(axis, 'inter-event time [s]', window, xlabel='event time $t_k$ [s]')
    fig.suptitle(f"{title or 'runs'}  -  {len(runs)} robots", fontsize=12)
    _save(fig, output, dpi)
    return {run.namespace: summary for run, summary in zip(runs, summaries)}
