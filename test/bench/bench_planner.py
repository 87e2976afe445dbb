"""Benchmark: the SLSQP planner against CasADi + IPOPT on the same transcription.

Run: ``.venv/bin/python test/bench/bench_planner.py [--nodes 50 100 200] [--repeats 5]``;
``--side-by-side RUNS``: only the planner against IPOPT (ms) from the reference at N = 100,
interleaved (the same load for both); ``--replan CASES [--replan-runs K] [--replan-seeds S]``:
replans (see :func:`replan_times`), the least of K runs per replan, pooled over the generator's
seeds 0 .. S-1. ``--planner-only``: no IPOPT rows (the default when casadi is not installed);
``--without-retry``: the planner without issue 22's closed-loop seed and retry of poor local
minima (before/after figures). The table is followed by issue 22's case: Fig. 1's line at
0.6 m/s for 18 s from the start (0, -0.25, -0.9) heading out of the lane, N = 100.

For Fig. 1 and the three-obstacle scenario at each N, prints the median wall and CPU time
after one warm-up (CPU time is the steadier figure on a shared machine), the iterations and
the cost of:

- ``planner``: :func:`wmr_planner.planning.solve` as shipped (side search included);
- ``slsqp exact`` / ``slsqp samples``: one SLSQP solve from the seed of the chosen sides,
  with the default exact per-interval rows of (9), or with the smooth 'samples' rows;
- ``ipopt samples (cond.)``: IPOPT on the identical condensed transcription (controls only,
  cost (7) discretised the same way, the 'samples' rows of (9) for every interval and
  obstacle, box bounds (6)) from the same seed;
- ``ipopt samples (ms)``: the same discretised problem in multiple-shooting form (states
  as variables, the exact arc step as equality constraints: sparse, IPOPT's best case),
  from the same seed and from the reference controls ('ref' start: no side chosen).

IPOPT gets exact Hessians by CasADi's automatic differentiation; it is not given the exact
interval-minimum rows, whose second derivatives are discontinuous (tried: it stalls for
thousands of iterations; ``--ipopt-exact`` shows it). casadi is a benchmark-only dependency
and imported only here.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import statistics
import time

import numpy as np
try:  # a benchmark-only dependency: the planner-only rows (--planner-only) run without it
    import casadi as ca
except ImportError:
    ca = None

from wmr_planner import planning, sides as side_search, solver as slsqp
from wmr_planner.scenario import load_scenario

SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'


def _arc(phi):
    small = ca.fabs(phi) < 1e-4
    s = ca.if_else(small, 1.0, phi)
    p2 = phi * phi
    a = ca.if_else(small, 1 - p2 / 6 + p2 * p2 / 120, ca.sin(s) / s)
    b = ca.if_else(small, phi / 2 - phi * p2 / 24, (1 - ca.cos(s)) / s)
    return a, b


def _step(x, y, th, v, w, tau):
    a, b = _arc(w * tau)
    c, s = ca.cos(th), ca.sin(th)
    return x + v * tau * (c * a - s * b), y + v * tau * (s * a + c * b), th + w * tau


def _sample_rows(tr, xk, yk, tk, vk, wk, xk1, yk1, j):
    """Build the 'samples' rows of (9) for interval k and obstacle j (as the planner does)."""
    ox, oy = tr.obstacles[j, :2]
    rho = tr.rho[j] + tr.sample_inflation()[j]
    qx, qy, _ = _step(xk, yk, tk, vk, wk, 0.5 * tr.dt)
    return [((qx - ox) ** 2 + (qy - oy) ** 2 - rho * rho) / (2 * rho),
            ((xk1 - ox) ** 2 + (yk1 - oy) ** 2 - rho * rho) / (2 * rho)]


def _exact_row(tr, xk, yk, tk, vk, wk, xk1, yk1, j):
    """Build the exact interval-minimum row (3 safeguarded Newton steps, as the planner)."""
    ox, oy = tr.obstacles[j, :2]
    rho, dt = tr.rho[j], tr.dt
    cx, cy = xk1 - xk, yk1 - yk
    proj = ((ox - xk) * cx + (oy - yk) * cy) / ca.fmax(cx * cx + cy * cy, 1e-24)
    tau = dt * ca.fmin(ca.fmax(proj, 0), 1)
    for _ in range(3):
        qx, qy, psi = _step(xk, yk, tk, vk, wk, tau)
        rx, ry = qx - ox, qy - oy
        f1 = vk * (rx * ca.cos(psi) + ry * ca.sin(psi))
        f2 = vk * vk + vk * wk * (ry * ca.cos(psi) - rx * ca.sin(psi))
        tau = ca.if_else(f2 > 1e-12, ca.fmin(ca.fmax(tau - f1 / f2, 0), dt), tau)
    qx, qy, _ = _step(xk, yk, tk, vk, wk, tau)
    f = ca.fmin(ca.fmin((qx - ox) ** 2 + (qy - oy) ** 2, (xk - ox) ** 2 + (yk - oy) ** 2),
                (xk1 - ox) ** 2 + (yk1 - oy) ** 2)
    return [(f - rho * rho) / (2 * rho)]


def _cost(tr, xs, ys, ths, u):
    ref, uref = tr.ref_states, tr.ref_controls
    cost = 0
    for k in range(tr.N + 1):
        cost += tr.c_p[k] * ((xs[k] - ref[k, 0]) ** 2 + (ys[k] - ref[k, 1]) ** 2)
        cost += tr.c_theta[k] * (ths[k] - ref[k, 2]) ** 2
    for k in range(tr.N):
        cost += tr.c_u[0] * (u[2 * k] - uref[k, 0]) ** 2
        cost += tr.c_u[1] * (u[2 * k + 1] - uref[k, 1]) ** 2
    return cost


class IpoptTranscription:
    """The planner's discretised problem in CasADi, condensed or multiple shooting."""

    def __init__(self, tr: planning.ShootingTranscription, form: str, rows: str = 'samples'):
        self.tr, self.form = tr, form
        n = tr.N
        u = ca.SX.sym('u', 2 * n)
        row = _sample_rows if rows == 'samples' else _exact_row
        if form == 'condensed':
            xs, ys, ths = [ca.SX(float(v)) for v in tr.state0]
            xs, ys, ths = [xs], [ys], [ths]
            for k in range(n):
                x, y, th = _step(xs[k], ys[k], ths[k], u[2 * k], u[2 * k + 1], tr.dt)
                xs.append(x)
                ys.append(y)
                ths.append(th)
            eq, variables = [], u
        else:
            z = ca.SX.sym('z', 3 * n)
            xs = [ca.SX(float(tr.state0[0]))] + [z[3 * k] for k in range(n)]
            ys = [ca.SX(float(tr.state0[1]))] + [z[3 * k + 1] for k in range(n)]
            ths = [ca.SX(float(tr.state0[2]))] + [z[3 * k + 2] for k in range(n)]
            eq = []
            for k in range(n):
                x, y, th = _step(xs[k], ys[k], ths[k], u[2 * k], u[2 * k + 1], tr.dt)
                eq += [x - xs[k + 1], y - ys[k + 1], th - ths[k + 1]]
            variables = ca.vertcat(u, z)
        ineq = []
        for k in range(n):
            for j in range(tr.obstacles.shape[0]):
                ineq += row(tr, xs[k], ys[k], ths[k], u[2 * k], u[2 * k + 1], xs[k + 1],
                            ys[k + 1], j)
        self.n_eq = len(eq)
        self.g = ca.vertcat(*eq, *ineq)
        self.f = _cost(tr, xs, ys, ths, u)
        self.x = variables
        self.check = ca.Function('check', [u] if form == 'condensed' else [variables],
                                 [self.f, self.g])
        self.solver = ca.nlpsol('ipopt', 'ipopt', {'x': variables, 'f': self.f, 'g': self.g},
                                {'ipopt.print_level': 0, 'print_time': 0, 'ipopt.sb': 'yes',
                                 'ipopt.tol': 1e-8, 'ipopt.max_iter': 3000})
        lim = tr.problem.limits
        self.lbx = np.tile(lim.lower, n)
        self.ubx = np.tile(lim.upper, n)
        if form != 'condensed':
            self.lbx = np.concatenate([self.lbx, np.full(3 * n, -np.inf)])
            self.ubx = np.concatenate([self.ubx, np.full(3 * n, np.inf)])
        self.lbg = np.zeros(self.g.shape[0])
        self.ubg = np.full(self.g.shape[0], np.inf)
        self.ubg[:self.n_eq] = 0.0

    def start(self, u0: np.ndarray) -> np.ndarray:
        if self.form == 'condensed':
            return u0.ravel()
        return np.concatenate([u0.ravel(), self.tr.rollout(u0)[1:].ravel()])

    def solve(self, u0: np.ndarray) -> tuple[np.ndarray, dict]:
        sol = self.solver(x0=self.start(u0), lbx=self.lbx, ubx=self.ubx, lbg=self.lbg,
                          ubg=self.ubg)
        u = np.array(sol['x'][:2 * self.tr.N]).reshape(-1, 2)
        return u, self.solver.stats()


def _timed(fn, repeats):
    """Median wall and CPU time of ``fn`` after one warm-up (CPU: the machine is shared)."""
    fn()  # warm-up
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return (statistics.median(wall), statistics.median(cpu)), out


def _clearance_mm(tr, u):
    u = tr.problem.limits.clip(u)
    g = tr.all_clearances(u, tr.rollout(u))
    rho = tr.rho[None, :]
    d = np.sqrt(np.maximum(2.0 * rho * g + rho * rho, 0.0)) - rho
    return 1e3 * float(d.min()) if d.size else float('inf')


# --without-retry: the planner before issue 22's poor-minimum handling (no closed-loop seed,
# no retry), for before/after figures in one run.
WITHOUT_RETRY = {'tracking_seed': False, 'retry_seeds': 0}


def run(nodes_list, repeats, ipopt_exact, planner_only=False, option_changes=None):
    rows = []
    for name in ('fig1', 'three_obstacles'):
        scenario = load_scenario(SCENARIOS / f'{name}.yaml')
        for nodes in nodes_list:
            problem = scenario.problem().regrid(nodes)
            options = dataclasses.replace(scenario.options, **(option_changes or {}))
            tr = planning.ShootingTranscription(problem)
            t, result = _timed(lambda: planning.solve(problem, options), repeats)
            rows.append((name, nodes, 'planner (side search incl.)', '-', t, result.iterations,
                         result.cost, 1e3 * result.min_clearance,
                         f'sides {",".join(result.sides)}; {result.total_iterations} its '
                         'in all'))
            sides = {j: side_search.LEFT if s == 'left' else side_search.RIGHT
                     for j, s in enumerate(result.sides)}
            u_seed = slsqp.side_seed(tr, sides, options)
            for between in ('exact', 'samples'):
                opts = planning.PlannerOptions(between=between)
                t, out = _timed(lambda: slsqp.solve_from_seed(tr, u_seed, opts), repeats)
                rows.append((name, nodes, f'slsqp {between}', 'seed', t, out.iterations,
                             out.cost, _clearance_mm(tr, out.u), f'{out.rows} rows'))
            variants = [('condensed', 'samples', 'seed'), ('multiple', 'samples', 'seed'),
                        ('multiple', 'samples', 'ref')]
            if planner_only:
                variants = []
            if ipopt_exact and nodes == 100:
                variants.append(('multiple', 'exact', 'seed'))
            for form, kind, start in variants:
                t0 = time.perf_counter()
                ip = IpoptTranscription(tr, form, kind)
                build = time.perf_counter() - t0
                u_start = u_seed if start == 'seed' else tr.ref_controls.copy()
                if form == 'condensed':  # same function values as the planner's
                    f, g = ip.check(u_start.ravel())
                    assert abs(float(f) - tr.objective(u_start)) < 1e-9 * max(1.0, float(f))
                reps = repeats if kind == 'samples' else 1
                t, (u, stats) = _timed(lambda: ip.solve(u_start), reps)
                u_clip = problem.limits.clip(u)
                label = f'ipopt {kind} ' + ('(cond.)' if form == 'condensed' else '(ms)')
                rows.append((name, nodes, label, start, t, stats['iter_count'],
                             tr.objective(u_clip), _clearance_mm(tr, u),
                             f'{stats["return_status"]}; build {build:.1f} s'))
    return rows


def replan_times(cases: int, window: float, nodes: int, max_obstacles: int, seed: int = 0,
                 option_changes=None):
    """Wall times [s] of replans: a 10 s window at N = ``nodes``, up to ``max_obstacles``.

    Each case: a 30 s line at 0.5 m/s, planned once; then, at a random time, 1 to
    ``max_obstacles`` random obstacles appear near the path ahead (some on it, forcing a side
    decision), and the planner replans from the plan in force (``ReplanSession.replan``,
    warm-started from the shifted plan). Timed: that replan's solve.
    """
    from wmr_planner.node_config import build_config, PARAMETERS
    from wmr_planner.reference import LineReference
    from wmr_planner.replanning import ReplanSession

    values = {spec.name: spec.check(spec.declared_default() if spec.default != 'double_array'
                                    else []) for spec in PARAMETERS}
    values.update(nodes=int(round(nodes * 30.0 / window)), window=window)
    config = build_config(values, planning.PlannerOptions(**(option_changes or {})))
    reference = LineReference(speed=0.5, duration=30.0)
    rng = np.random.default_rng(seed)
    times, failures = [], 0

    def timed_solve(problem, options, seed_u):
        t0, c0 = time.perf_counter(), time.process_time()
        out = planning.solve(problem, options, seed=seed_u)
        times.append((time.perf_counter() - t0, time.process_time() - c0))
        return out

    for _ in range(cases):
        session = ReplanSession()
        session.accept(session.first(0, config, reference, np.zeros((0, 3)),
                                     lambda p, o, u: planning.solve(p, o)))
        t_now = float(rng.uniform(2.0, 15.0))
        m = int(rng.integers(1, max_obstacles + 1))
        x0 = 0.5 * t_now
        obs = np.column_stack([x0 + rng.uniform(1.5, 4.5, m), rng.uniform(-0.6, 0.6, m),
                               rng.uniform(0.1, 0.3, m)])
        try:
            session.replan(int(t_now * 1e9), config, reference, obs, None, timed_solve)
        except planning.SolverError:
            failures += 1
        except Exception:  # an infeasible layout (start inside a disc): not a replan
            failures += 1
    return np.array(times), failures


def heading_out(repeats: int, option_changes=None):
    """Issue 22's case: CPU [s] (median), cost and end gap [m] of the plan, N = 100."""
    from wmr_planner.reference import LineReference

    problem = planning.PlanningProblem.create(LineReference(speed=0.6, duration=18.0),
                                              nodes=100, initial_state=(0.0, -0.25, -0.9))
    options = planning.PlannerOptions(**(option_changes or {}))
    (_, cpu), result = _timed(lambda: planning.solve(problem, options), repeats)
    end = result.trajectory.states[-1, :2] - problem.grid.states[-1, :2]
    return cpu, result, float(np.hypot(*end))


def side_by_side(runs: int):
    """CPU [s] of the planner and of IPOPT (ms) from the reference at N = 100, interleaved.

    One warm-up each, then ``runs`` rounds of one planner solve and one IPOPT solve, so both
    see the same load; returns {case: (planner times, IPOPT times)}.
    """
    out = {}
    for name in ('fig1', 'three_obstacles'):
        scenario = load_scenario(SCENARIOS / f'{name}.yaml')
        problem = scenario.problem().regrid(100)
        tr = planning.ShootingTranscription(problem)
        ip = IpoptTranscription(tr, 'multiple', 'samples')
        u_ref = tr.ref_controls.copy()
        fns = (lambda: planning.solve(problem, scenario.options), lambda: ip.solve(u_ref))
        times = ([], [])
        for fn in fns:
            fn()
        for _ in range(runs):
            for fn, t in zip(fns, times):
                c0 = time.process_time()
                fn()
                t.append(time.process_time() - c0)
        out[name] = times
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--nodes', type=int, nargs='+', default=[50, 100, 200])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--ipopt-exact', action='store_true',
                        help='also run IPOPT on the exact interval-minimum rows (slow)')
    parser.add_argument('--replan', type=int, metavar='CASES', default=0,
                        help='instead: time CASES replans (10 s window, N = 50 and 100, up to '
                             '5 obstacles) and print p50/p95/max')
    parser.add_argument('--replan-runs', type=int, metavar='K', default=1,
                        help='with --replan: run the same replans K times and take the least '
                             'time of each (steadier on a shared machine)')
    parser.add_argument('--replan-seeds', type=int, metavar='S', default=1,
                        help='with --replan: pool the replans of generator seeds 0 .. S-1 '
                             '(S x CASES replans: the p95 of one draw of 200 moves by 10-25%%)')
    parser.add_argument('--side-by-side', type=int, metavar='RUNS', default=0,
                        help='instead: the planner and IPOPT (ms) from the reference at N = '
                             '100, interleaved RUNS times; print min/median CPU and the ratio')
    parser.add_argument('--planner-only', action='store_true',
                        help='only the SLSQP rows (no IPOPT; the default without casadi)')
    parser.add_argument('--without-retry', action='store_true',
                        help="the planner without issue 22's closed-loop seed and retry of poor "
                             'local minima (tracking_seed false, retry_seeds 0): before/after')
    args = parser.parse_args()
    changes = WITHOUT_RETRY if args.without_retry else None
    blas = planning.limit_blas_threads(1)  # noqa: F841 (kept for the run)
    if args.side_by_side:
        for name, (mine, ipopt) in side_by_side(args.side_by_side).items():
            lo, med = min(mine) / min(ipopt), statistics.median(mine) / statistics.median(ipopt)
            print(f'{name} N=100, CPU min/median: planner {1e3 * min(mine):.1f}/'
                  f'{1e3 * statistics.median(mine):.1f} ms, IPOPT (ms) from the reference '
                  f'{1e3 * min(ipopt):.1f}/{1e3 * statistics.median(ipopt):.1f} ms: '
                  f'{lo:.2f}x/{med:.2f}x')
        return
    if args.replan:
        for n in (50, 100):
            pooled, failed = [], 0
            for seed in range(max(1, args.replan_seeds)):
                runs = [replan_times(args.replan, 10.0, n, 5, seed=seed, option_changes=changes)
                        for _ in range(max(1, args.replan_runs))]
                same = [r[0] for r in runs if len(r[0]) == len(runs[0][0])]  # same solves
                pooled.append(np.min(same, axis=0))
                failed += max(r[1] for r in runs)
            t = np.concatenate(pooled)
            seeds = '' if args.replan_seeds <= 1 else f', seeds 0-{args.replan_seeds - 1}'
            for i, kind in enumerate(('wall', 'cpu')):
                print(f'replan, 10 s window, N = {n}, 1-5 obstacles{seeds}, {kind}: '
                      f'{len(t)} solves, '
                      f'p50 {1e3 * np.percentile(t[:, i], 50):.1f} ms, '
                      f'p95 {1e3 * np.percentile(t[:, i], 95):.1f} ms, '
                      f'max {1e3 * t[:, i].max():.1f} ms; {failed} failed or infeasible')
        return
    planner_only = args.planner_only or ca is None
    if ca is None and not args.planner_only:
        print('bench_planner: casadi is not installed: the SLSQP rows only (--planner-only)')
    rows = run(args.nodes, args.repeats, args.ipopt_exact, planner_only, changes)
    header = ('case', 'N', 'solver', 'start', 'wall [ms]', 'cpu [ms]', 'iters', 'cost',
              'clear. [mm]', 'note')
    print('| ' + ' | '.join(header) + ' |')
    print('|' + '---|' * len(header))
    for case, n, solver, start, (wall, cpu), its, cost, clear, note in rows:
        print(f'| {case} | {n} | {solver} | {start} | {1e3 * wall:.1f} | {1e3 * cpu:.1f} | '
              f'{its} | {cost:.6f} | {clear:.2f} | {note} |')
    print()
    cpu, result, gap = heading_out(max(1, min(args.repeats, 3)), changes)
    print(f'heading out (issue 22) N=100: cpu {1e3 * cpu:.1f} ms, cost {result.cost:.6g}, end '
          f"{gap:.3f} m from the reference's end, {result.retries} retries, "
          f'{result.total_iterations} its in all')
    print()
    for case in ('fig1', 'three_obstacles'):
        pick = {r[2] + '/' + r[3]: r for r in rows if r[0] == case and r[1] == 100}
        if not pick or planner_only:
            continue
        best_ipopt = min((r for k, r in pick.items() if k.startswith('ipopt samples')
                          and k.endswith('/seed')), key=lambda r: r[4][1])
        ipopt_ref = pick['ipopt samples (ms)/ref']
        comparisons = [(label, best_ipopt, f'the fastest IPOPT ({best_ipopt[2]}, seed)')
                       for label in ('slsqp exact/seed', 'slsqp samples/seed',
                                     'planner (side search incl.)/-')]
        comparisons.append(('planner (side search incl.)/-', ipopt_ref,
                            'IPOPT (ms) from the reference'))
        for label, other, what in comparisons:
            r = pick[label]
            print(f'{case} N=100: {label:30s} {r[4][1] / other[4][1]:5.2f}x the CPU time '
                  f'({r[4][0] / other[4][0]:5.2f}x wall) of {what}, '
                  f'cost {r[6] / other[6] - 1:+.3%}')


if __name__ == '__main__':
    main()
