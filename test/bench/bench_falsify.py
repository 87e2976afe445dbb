"""A worst-case search against the safety filter's guarantee (issue 22 item 6).

Run: ``.venv/bin/python test/bench/bench_falsify.py [--evaluations 2000] [--workers 1]
[--seed 0] [--duration 2.0]``.

The claim under test (``wmr_safety/wmr_safety/safety.py``, docs/safety.md): from a true state
in the kept set K (every barrier of the look-ahead point >= 0), with obstacles announced while
the state is in their kept set, the disturbance and the odometry error within the declared
bounds, and the disturbance off at rest, the robot's centre stays in the lane (``|d| <=
r_hw``) and its disc ``eps_s`` clear of every obstacle. A state outside K must be reported
(``unsafe_start``, ``announced_too_late``).

The loop is ROS-free, through the simulator core (:class:`wmr_sim.simulator.Simulator`, the
core of ``sim_node``, 5 ms physics, odometry every 10 ms, the declared ``T`` 20 ms) and the
filter alone (:class:`wmr_safety.safety.SafetyFilter`) on a nominal command that is a blend of
a Kanayama tracker and a constant adversarial command (speeds up to v_max). Two adversaries:

- per physics step, the simulator's disturbance hook picks the corner ``(+-dbar_v,
  +-dbar_w)`` that minimises the rate of the active barrier (the smallest true one) at the
  true state (none at rest: assumption A2);
- per tick, of the odometry errors on the boundary of the declared bound (position +-e_xy
  along the active barrier's normal, heading +-e_theta), the one whose filtered command gives
  the lowest true rate (what-if copies of the filter, :meth:`SafetyFilter.fork`).

Over them, :func:`scipy.optimize.differential_evolution` searches the start state near the
boundary of K (lateral offset, heading), the reference (a line, or a bend of radius >= 0.5 m
to either side, at 0.2-1 m/s), the nominal command, whether the command is held while it
passes the per-tick check (as the controller does) or re-solved every tick, and an obstacle
announced during the run (time, distance beyond its kept set, bearing, radius). Each
evaluation's score is its worst true margin, from the simulator's ground truth and exact
geometry: ``r_hw - dist(p, path)`` (the dense polyline of the path, the lane the filter and
the summary use, brute force over every segment, with the extensions along the start pose's
heading and the end tangent) and ``|p - c| - R - r - eps_s`` (:meth:`Simulator.gaps`). Runs
that start outside K (or whose obstacle is announced inside it) are *judged* only on being
reported; they score 1 + their distance to K, which steers the search to the boundary.

A violation is a judged run with a margin below -1e-9 m, or a run outside K that the filter
did not report. The last line is ``falsify: evaluations N, violations V, worst margin M m``.

Measured 2026-12-24 00:16 UTC (load average 11-14 on the 2-core machine, other engineers'
tests running): 2040 evaluations, 1989 judged, 51 outside K (all 51 reported), 0 violations,
worst margin +0.0037 m (a start at the lane's edge heading out); 1364 s wall, about 330 s of
CPU on one core (0.15 s per evaluation). Again at 00:29 UTC with the final filter (commit
2da664e), load 5-6: the same figures, 430 s wall. Against the filter before issue 22, 120
evaluations find 14 violations, worst margin -0.0504 m.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import sys
import time
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from scipy.optimize import differential_evolution

from wmr_common.lane import LanePath
from wmr_common.unicycle import ActuatorLimits, TimedTrajectory
from wmr_safety.safety import SafetyConfig, SafetyFilter
from wmr_sim.simulator import Simulator, SimulatorConfig

#: The declared bounds of bench_safety.py (the benchmark's, harder than the defaults).
BOUNDS = {'disturbance_bound_v': 0.1, 'disturbance_bound_omega': 0.6,
          'odom_error_xy': 0.01, 'odom_error_theta': 0.02}
LIMITS = ActuatorLimits()
PHYSICS_DT = 0.005
ODOM_EVERY = 2
#: (name, lower, upper) of the search space.
SPACE = [
    ('bend', 0.0, 2.0),            # < 1: a line; >= 1: a bend after the start point
    ('radius', 0.5, 3.0),          # bend radius [m]
    ('side', -1.0, 1.0),           # bend to the left (> 0) or right
    ('offset', -1.03, 1.03),       # q's lateral offset / (r_hw - l - 2 e_h): |.| > 1 is outside K
    ('heading', -math.pi, math.pi),  # start heading relative to the path [rad]
    ('v_nom', LIMITS.v_min, LIMITS.v_max),
    ('w_nom', LIMITS.omega_min, LIMITS.omega_max),
    ('blend', 0.0, 1.0),           # weight of the tracker in the nominal command
    ('t_obs', 0.0, 1.5),           # announcement time [s] (> 1.2: no obstacle)
    ('d_obs', -0.02, 0.3),         # true h of the obstacle at its announcement [m]
    ('bearing', -1.6, 1.6),        # obstacle direction from the heading [rad]
    ('r_obs', 0.05, 0.4),          # obstacle radius [m]
    ('v_ref', 0.2, 1.0),           # reference speed [m/s]
    ('hold', 0.0, 1.0),            # > 0.5: hold the command while it passes the check
    ('lead', 0.05, 1.0),           # path before the start point [m] (its start cap)
]


def safety_config() -> SafetyConfig:
    """Return the filter of the search: the defaults with the benchmark's declared bounds."""
    return SafetyConfig(limits=LIMITS, **BOUNDS)


def reference(x: Sequence[float]) -> tuple[TimedTrajectory, float, float]:
    """Return ``(trajectory, curvature, start time)`` of the parameters ``x``."""
    v_ref = float(x[12])
    lead_t = float(x[14]) / v_ref
    if x[0] < 1.0:
        kappa, omega = 0.0, 0.0
        duration = lead_t + 6.0
    else:
        radius = float(x[1])
        kappa = 1.0 / radius
        omega = math.copysign(v_ref / radius, x[2])
        # At most 270 degrees of arc, so the path never comes back near the start.
        duration = lead_t + min(6.0, 1.5 * math.pi * radius / v_ref)
    n = int(math.ceil(duration / 0.05))
    t = np.linspace(0.0, n * 0.05, n + 1)
    controls = np.array([[v_ref, 0.0 if tk < lead_t - 1e-9 else omega] for tk in t[:-1]])
    return TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0], controls), kappa, lead_t


class PathGeometry:
    """Exact distance to the lane's path: its dense polyline, brute force over every segment.

    The lane is the path itself with round caps at both ends (``wmr_common.lane``), so the
    distance to the union of the segments is the lane's distance.
    """

    def __init__(self, trajectory: TimedTrajectory) -> None:
        _, states = trajectory.dense(4)
        pts = [states[0, :2]]
        for s in states[1:, :2]:
            if np.hypot(*(s - pts[-1])) > 1e-9:
                pts.append(s)
        self.points = np.array(pts)
        self._a = self.points[:-1]
        self._ab = self.points[1:] - self._a
        self._length_sq = np.sum(self._ab * self._ab, axis=1)
        self._last = 0

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance of each point of ``xy`` (shape (N, 2)) from the path [m]."""
        a, ab, length_sq = self._a, self._ab, self._length_sq
        best = np.full(len(xy), np.inf)
        for chunk in range(0, len(xy), 256):
            p = xy[chunk:chunk + 256, None, :]
            s = np.clip(np.sum((p - a) * ab, axis=2) / length_sq, 0.0, 1.0)
            d = np.hypot(*np.moveaxis(p - (a + s[..., None] * ab), 2, 0))
            best[chunk:chunk + 256] = d.min(axis=1)
        return best

    def nearest(self, x: float, y: float) -> tuple[float, float, float]:
        """Return ``(distance, ux, uy)``: the unit vector from the nearest point to (x, y).

        For the adversary only (not an oracle): a window of 80 segments about the last
        answer, the whole path when the answer is at the window's edge.
        """
        lo = max(0, self._last - 40)
        for window in (slice(lo, lo + 80), slice(0, len(self._a))):
            a, ab = self._a[window], self._ab[window]
            rx, ry = x - a[:, 0], y - a[:, 1]
            s = np.clip((rx * ab[:, 0] + ry * ab[:, 1]) / self._length_sq[window], 0.0, 1.0)
            rx -= s * ab[:, 0]
            ry -= s * ab[:, 1]
            dist = np.hypot(rx, ry)
            j = int(np.argmin(dist))
            if window.start == 0 and window.stop >= len(self._a) or 0 < j < len(dist) - 1 \
                    or (j == 0 and window.start == 0):
                break
        self._last = (window.start or 0) + j
        d = float(dist[j])
        if d <= 0.0:
            return 0.0, 0.0, 0.0
        return d, float(rx[j]) / d, float(ry[j]) / d


def _active(cfg: SafetyConfig, pose: Sequence[float], path: PathGeometry,
            obstacle: tuple[float, float, float] | None) -> tuple[float, float, float]:
    """Return ``(h, grad_x, grad_y)`` of the smallest true barrier at the look-ahead point."""
    l_ = cfg.look_ahead
    qx, qy = pose[0] + l_ * math.cos(pose[2]), pose[1] + l_ * math.sin(pose[2])
    dist, ux, uy = path.nearest(qx, qy)
    best = (cfg.lane_half_width - l_ - dist, -ux, -uy)
    if obstacle is not None:
        rx, ry = qx - obstacle[0], qy - obstacle[1]
        dist = math.hypot(rx, ry)
        inflated = obstacle[2] + cfg.robot_radius + cfg.safety_margin + l_
        if dist - inflated < best[0] and dist > 0.0:
            best = (dist - inflated, rx / dist, ry / dist)
    return best


def _rate_row(cfg: SafetyConfig, theta: float, gx: float, gy: float) -> tuple[float, float]:
    """Return ``a = M(theta)^T grad_q h``: the barrier's rate is ``a_v v + a_w omega``."""
    co, si = math.cos(theta), math.sin(theta)
    return gx * co + gy * si, cfg.look_ahead * (gy * co - gx * si)


def evaluate(x: Sequence[float], duration: float = 2.0) -> dict[str, Any]:
    """Run one closed loop of the parameters ``x``; return its score and verdict."""
    cfg = safety_config()
    dv, dw = cfg.disturbance_bound_v, cfg.disturbance_bound_omega
    exy, eth = cfg.odom_error_xy, cfg.odom_error_theta
    e_h = exy + cfg.look_ahead * eth
    traj, kappa, t_start = reference(x)
    (px, py, pth), _ = traj.sample_scalar(t_start)
    psi = float(x[4])
    theta0 = pth + psi
    h0 = cfg.lane_half_width - cfg.look_ahead
    lateral = float(x[3]) * (h0 - 2.0 * e_h) - cfg.look_ahead * math.sin(psi)
    start = (px - lateral * math.sin(pth), py + lateral * math.cos(pth), theta0)
    geometry = PathGeometry(traj)
    filt = SafetyFilter(cfg)
    filt.set_lane(LanePath(traj), kappa)
    sim = Simulator(SimulatorConfig(dt=PHYSICS_DT, initial_state=start,
                                    robot_radius=cfg.robot_radius, limits=LIMITS,
                                    disturbance_bound_v=dv, disturbance_bound_omega=dw))
    obstacle: list[tuple[float, float, float]] = []
    clock = [t_start]

    def hook(pose: tuple[float, float, float],
             applied: tuple[float, float]) -> tuple[float, float]:
        _, gx, gy = _active(cfg, pose, geometry, obstacle[0] if obstacle else None)
        a_v, a_w = _rate_row(cfg, pose[2], gx, gy)
        return (-math.copysign(dv, a_v), -math.copysign(dw, a_w))

    sim.disturbance_hook = hook
    # The true start: in K when every barrier of q >= 0 (exact geometry).
    q0 = np.array([[start[0] + cfg.look_ahead * math.cos(theta0),
                    start[1] + cfg.look_ahead * math.sin(theta0)]])
    h_start = h0 - float(geometry.distance(q0)[0])
    judged = h_start >= 0.0
    reported = False
    outside_gap = 0.0 if judged else -h_start
    announce = float(x[8]) if x[8] <= 1.2 else math.inf
    hold = x[13] > 0.5
    held: tuple[float, float] | None = None
    nominal_const = (float(x[5]), float(x[6]))
    blend = float(x[7])
    ticks = int(round(duration / (ODOM_EVERY * PHYSICS_DT)))
    truth = [sim.state[:2].copy()]
    worst_obstacle = math.inf
    for k in range(ticks):
        t_rel = k * ODOM_EVERY * PHYSICS_DT
        tau = t_start + t_rel
        clock[0] = tau
        pose = sim.state
        if not obstacle and t_rel >= announce:
            l_ = cfg.look_ahead
            qx, qy = pose[0] + l_ * math.cos(pose[2]), pose[1] + l_ * math.sin(pose[2])
            radius = float(x[11])
            reach = radius + cfg.robot_radius + cfg.safety_margin + l_ + float(x[9])
            bearing = pose[2] + float(x[10])
            centre = (qx + reach * math.cos(bearing), qy + reach * math.sin(bearing), radius)
            obstacle.append(centre)
            sim.set_obstacles([list(centre)])
            filt.set_obstacles([centre])
            if x[9] < 0.0:
                judged = False
                outside_gap = max(outside_gap, -float(x[9]))
        # The nominal command: Kanayama tracker blended with the constant command.
        (rx, ry, rth), (rv, rw) = traj.sample_scalar(min(tau, traj.duration))
        co, si = math.cos(pose[2]), math.sin(pose[2])
        ex = co * (rx - pose[0]) + si * (ry - pose[1])
        ey = -si * (rx - pose[0]) + co * (ry - pose[1])
        eth_ = math.atan2(math.sin(rth - pose[2]), math.cos(rth - pose[2]))
        track = (rv * math.cos(eth_) + 1.0 * ex, rw + rv * (4.0 * ey + 2.0 * math.sin(eth_)))
        nominal = (blend * track[0] + (1.0 - blend) * nominal_const[0],
                   blend * track[1] + (1.0 - blend) * nominal_const[1])
        # The odometry adversary.
        h, gx, gy = _active(cfg, pose, geometry, obstacle[0] if obstacle else None)
        best = None
        # Far from every boundary (h > 5 cm) one error; near one, the worst of four.
        errors = ([(1.0, 1.0 if k % 2 else -1.0)] if h > 0.05
                  else [(sxy, sth) for sxy in (-1.0, 1.0) for sth in (-1.0, 1.0)])
        for sxy, sth in errors:
            meas = (pose[0] + sxy * exy * gx, pose[1] + sxy * exy * gy, pose[2] + sth * eth)
            what_if = filt.fork()
            what_if.build(*meas, time=tau)
            if hold and held is not None and what_if.slack(*held) >= 0.0 and k % 25:
                cmd = held
                result = None
            else:
                result = what_if.solve(*nominal)
                cmd = (result.v, result.omega)
            a_v, a_w = _rate_row(cfg, pose[2], gx, gy)
            rate = (a_v * cmd[0] + a_w * cmd[1]
                    - (0.0 if cmd == (0.0, 0.0) else abs(a_v) * dv + abs(a_w) * dw))
            if best is None or rate < best[0]:
                best = (rate, what_if, cmd, result)
        assert best is not None
        _, filt, held, result = best
        if result is not None and (result.unsafe_start or result.announced_too_late):
            reported = True
        if filt.unsafe_start or filt.announced_too_late:
            reported = True
        sim.set_command(*held)
        for _ in range(ODOM_EVERY):
            sim.step()
            truth.append(sim.state[:2].copy())
            if obstacle:
                worst_obstacle = min(worst_obstacle,
                                     float(sim.gaps()[0]) - cfg.safety_margin)
    lane_margin = float(np.min(cfg.lane_half_width - geometry.distance(np.array(truth))))
    margin = min(lane_margin, worst_obstacle)
    hidden = (not judged) and not reported
    violation = (judged and margin < -1e-9) or hidden
    score = margin if judged else 1.0 + outside_gap
    return {'score': score, 'margin': margin, 'judged': judged, 'reported': reported,
            'violation': violation, 'hidden': hidden, 'x': list(map(float, x))}


def _evaluate_default(x: Sequence[float]) -> dict[str, Any]:
    return evaluate(x, _DURATION[0])


_DURATION = [2.0]


def _init_worker(duration: float) -> None:
    _DURATION[0] = duration


class Recorder:
    """The map-like ``workers`` of differential_evolution that also keeps every evaluation."""

    def __init__(self, pool: Any | None) -> None:
        self.pool = pool
        self.rows: list[dict[str, Any]] = []

    def __call__(self, func: Callable[[Any], float], xs: Iterable[Any]) -> list[float]:
        """Evaluate ``xs`` (DE's objective ``func`` is the score of :func:`evaluate`)."""
        xs = [np.asarray(x) for x in xs]
        mapper = self.pool.map if self.pool is not None else map
        rows = list(mapper(_evaluate_default, xs))
        self.rows.extend(rows)
        return [r['score'] for r in rows]


def _score(x: Sequence[float]) -> float:
    return float(evaluate(x, _DURATION[0])['score'])


def main(argv: list[str] | None = None) -> int:
    """Run the search; print the worst cases and the summary line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--evaluations', type=int, default=2000,
                        help='closed-loop evaluations, at least (default 2000)')
    parser.add_argument('--workers', type=int, default=1)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--duration', type=float, default=2.0,
                        help='simulated seconds per evaluation (default 2.0)')
    args = parser.parse_args(argv)
    if args.evaluations < 1 or args.workers < 1 or not args.duration > 0.0:
        parser.error('--evaluations, --workers and --duration must be positive')
    _DURATION[0] = args.duration
    dim = len(SPACE)
    popsize = 8
    per_generation = popsize * dim
    maxiter = max(0, int(math.ceil(args.evaluations / per_generation)) - 1)
    pool = (multiprocessing.Pool(args.workers, _init_worker, (args.duration,))
            if args.workers > 1 else None)
    recorder = Recorder(pool)
    wall = time.perf_counter()
    try:
        differential_evolution(_score, [(lo, hi) for _, lo, hi in SPACE], popsize=popsize,
                               maxiter=maxiter, tol=0.0, atol=0.0, polish=False,
                               seed=args.seed, workers=recorder, updating='deferred',
                               init='latinhypercube')
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    wall = time.perf_counter() - wall
    rows = recorder.rows
    judged = [r for r in rows if r['judged']]
    outside = [r for r in rows if not r['judged']]
    violations = [r for r in rows if r['violation']]
    worst = min((r['margin'] for r in judged), default=math.inf)
    print(f'bench_falsify: {len(rows)} closed-loop evaluations in {wall:.1f} s '
          f'({args.workers} worker(s)), {args.duration} s each; declared bounds {BOUNDS}')
    print(f'  judged (true start and announcements in K): {len(judged)}; outside K: '
          f'{len(outside)}, reported by the filter: {sum(r["reported"] for r in outside)}')
    names = [name for name, _, _ in SPACE]
    for r in sorted(judged, key=lambda r: r['margin'])[:3]:
        params = ', '.join(f'{n} {v:.3f}' for n, v in zip(names, r['x']))
        print(f'  margin {r["margin"]:+.5f} m: {params}')
    for r in violations[:5]:
        kind = 'unreported start outside K' if r['hidden'] else 'margin below 0'
        print(f'  VIOLATION ({kind}): margin {r["margin"]:+.5f} m at {r["x"]}')
    print(f'falsify: evaluations {len(rows)}, violations {len(violations)}, '
          f'worst margin {worst:.4f} m')
    return 1 if violations else 0


if __name__ == '__main__':
    sys.exit(main())
