"""Batch sweeps over seeds, gains and layouts on the ROS-free closed loop (issue 14 item 3).

Usage (``bringup_scripts/sweep.py`` or ``python -m wmr_bringup.sweep``)::

    sweep.py SCENARIO --runs N --seed S [--set key=value ...] [--vary key=lo:hi ...]
             [--grid key=lo:hi:n ...] [--random-obstacles SPEC] --out DIR
             [--engine local|ray] [--address ADDR] [--workers K]

Each run is the scenario with the options applied (keys: :mod:`wmr_bringup.sweep_spec`),
planned by the planner core (once per distinct layout; runs of the same layout share the plan)
and tracked by the controller core against the simulator core, with the parameters the nodes
would get from ``run_scenario.py`` (:mod:`wmr_bringup.sweep_params`): the same cores as the
nodes, without ROS, clocks or processes per robot. ``--runs`` runs are made at every point of
the ``--grid`` options (one point without grids). ``--random-obstacles SPEC`` adds obstacles
placed at random along the reference to each run, unannounced by default
(:class:`wmr_bringup.sweep_spec.RandomObstacles`).

Outputs in DIR:

* ``results.csv``: one row per run: ``run``, ``seed``, ``grid_point`` (with grids), the varied
  values (one column per ``--vary``/``--grid`` key), the first robot's ``summary.json`` figures
  under their names (:data:`wmr_bringup.sweep_run.SUMMARY_COLUMNS`), ``completed``,
  ``total_collisions`` (all robots), the plan's cost and clearance, ``error`` (empty, or why a
  run gave no figures), then the wall-time columns :data:`WALL_COLUMNS`;
* ``runs/run_NNNNNN.json``: each run's summary in summary.json's layout (written as runs finish,
  so an interrupted sweep keeps them);
* ``aggregates.csv`` and ``sweep.png``: per varied key, collisions and update reduction
  (:mod:`wmr_bringup.sweep_plot`);
* ``sweep.json``: the options, the engine, the number of runs, the wall time and the rate.

Engines: ``local`` (default) a process pool of ``--workers`` processes (default: the CPU count;
1 runs in this process); ``ray`` Ray tasks on a local instance (127.0.0.1) or on the cluster at
``--address``, with the WMR packages shipped in a ``runtime_env``. The same ``--seed`` gives the
same table with any engine and worker count (wall-time columns aside).

Exit codes: 0 every run gave its figures (collisions are results, not failures); 1 some run
failed (its row has the error; the others are kept); 2 bad input (one line naming the option
or field; nothing run, DIR untouched); 130 interrupted (the finished runs are written).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import math
import os
import pathlib
import shutil
import sys
import time
from typing import Any, Sequence

import numpy as np
import yaml

from wmr_bringup import sweep_spec as spec
from wmr_bringup.sweep_plot import aggregate, plot_sweep, read_results, write_aggregates
from wmr_bringup.sweep_run import PlanTask, RunTask, SUMMARY_COLUMNS

#: Columns that carry wall time or where a run ran: they differ between repeated sweeps.
WALL_COLUMNS = ('wall_time', 'cpu_time', 'plan_solve_time', 'worker')
#: More corners than this (2^k for k varied keys) are not all checked up front.
_MAX_CORNER_KEYS = 6


class _Progress:
    """A progress bar on stderr: tqdm when installed, else one updated line.

    Off when stderr is not a terminal.
    """

    def __init__(self, total: int, enabled: bool) -> None:
        self.total = total
        self.enabled = enabled
        self.done = 0
        self._bar = None
        self._started = time.monotonic()
        self._shown = 0.0
        if enabled:
            try:
                from tqdm import tqdm  # type: ignore[import-untyped]
                self._bar = tqdm(total=total, unit='run', file=sys.stderr)
            except ImportError:
                self._bar = None

    def update(self) -> None:
        self.done += 1
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(1)
            return
        now = time.monotonic()
        if now - self._shown < 0.2 and self.done < self.total:
            return
        self._shown = now
        rate = self.done / max(now - self._started, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        sys.stderr.write(f'\rsweep: {self.done}/{self.total} runs '
                         f'({100.0 * self.done / self.total:.0f}%), {60.0 * rate:.0f} runs/min, '
                         f'{left:.0f} s left   ')
        sys.stderr.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        elif self.enabled:
            sys.stderr.write('\n')
            sys.stderr.flush()


@dataclasses.dataclass
class Prepared:
    """A validated sweep: its rows, the plan and run tasks, and the rows that cannot run."""

    scenario_name: str
    settings: list[spec.Setting]
    rows: list[spec.Row]
    plans: list[PlanTask]
    tasks: list[RunTask]
    row_errors: dict[int, str]
    #: Each row's scenario, the options and its random obstacles applied (by run).
    scenarios: dict[int, dict] = dataclasses.field(default_factory=dict)


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='sweep.py', description=__doc__.split('\n\n')[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='Keys: wmr_bringup/wmr_bringup/sweep_spec.py; the scenario format: '
               'wmr_planner/wmr_planner/scenario.py.')
    parser.add_argument('scenario', help='scenario YAML file')
    parser.add_argument('--runs', type=int, default=1, metavar='N',
                        help='runs (per grid point with --grid; default 1)')
    parser.add_argument('--seed', type=int, default=0, metavar='S',
                        help='seed of the whole sweep (row seeds and --vary draws; default 0)')
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                        dest='sets', help='one value for every run (YAML), e.g. '
                                          'controller.mode=periodic')
    parser.add_argument('--vary', action='append', default=[], metavar='KEY=LO:HI',
                        help='a uniform draw per run, e.g. controller.alpha=1.0:2.0')
    parser.add_argument('--grid', action='append', default=[], metavar='KEY=LO:HI:N',
                        help='N equally spaced values, e.g. obstacles[0].y=-0.3:0.3:7')
    parser.add_argument('--random-obstacles', default=None, metavar='SPEC',
                        help="obstacles placed at random along the reference in each run "
                             "(YAML), unannounced unless known: true, e.g. '{count: [1, 4], "
                             "radius: [0.1, 0.5], speed: [0, 0.2], appear_at: [0, 10]}'")
    parser.add_argument('--out', required=True, metavar='DIR', help='output directory')
    parser.add_argument('--engine', choices=('local', 'ray'), default='local',
                        help='local process pool (default) or Ray')
    parser.add_argument('--address', default=None, metavar='ADDR',
                        help='Ray cluster address (with --engine ray; default: start a local '
                             'instance)')
    parser.add_argument('--workers', type=int, default=None, metavar='K',
                        help='worker processes (default: CPU count; Ray: the cluster CPUs)')
    return parser


def _one_line(text: object) -> str:
    return ' '.join(str(text).split())


def node_defaults() -> dict[str, dict[str, Any]]:
    """Return the declared defaults of controller_node's and sim_node's parameters."""
    from wmr_bringup.sweep_params import controller_values, sim_values
    return {'controller': controller_values({}), 'sim': sim_values({})}


def _setups(data: dict, path: pathlib.Path) -> tuple[Any, tuple]:
    """Parse ``data`` as the scenario and translate it for the cores (ValueError if bad)."""
    from wmr_bringup.sweep_params import robot_setups
    from wmr_planner.scenario import parse_scenario

    scenario = parse_scenario(data, path)
    return scenario, tuple(robot_setups(scenario))


def _check_corners(base: dict, path: pathlib.Path, settings: Sequence[spec.Setting],
                   defaults: dict) -> None:
    """Validate the scenario at the corners of the varied ranges (and with the --set values).

    Box and linear rules hold everywhere in a box when they hold at its corners, which is
    what the nodes' ranges and cross-parameter rules are.
    """
    from wmr_bringup.sweep_params import check_setup

    fixed = [(s, s.value) for s in settings if s.option == 'set']
    ranged = [s for s in settings if s.option != 'set']
    if len(ranged) <= _MAX_CORNER_KEYS:
        corners = list(itertools.product(*[(s._cast(s.lo), s._cast(s.hi)) for s in ranged]))
    else:
        corners = [tuple(s._cast(s.lo) for s in ranged), tuple(s._cast(s.hi) for s in ranged)]
    for corner in corners:
        pairs = fixed + list(zip(ranged, corner))
        where = ', '.join(f'{s.key.text}={v!r}' for s, v in zip(ranged, corner))
        try:
            _, setups = _setups(spec.apply(base, pairs, defaults), path)
            for setup in setups:
                check_setup(setup)
        except ValueError as exc:
            prefix = f'at {where}: ' if where else ''
            raise spec.SweepInputError(f'{prefix}{_one_line(exc)}') from None


def prepare(args: argparse.Namespace) -> Prepared:
    """Validate the options and build every row's tasks (SweepInputError / ScenarioError)."""
    from wmr_planner.scenario import load_scenario

    if args.runs < 1:
        raise spec.SweepInputError(f'--runs must be >= 1, got {args.runs}')
    if not 0 <= args.seed <= spec.MAX_SEED:
        raise spec.SweepInputError(f'--seed must be in [0, {spec.MAX_SEED}], got {args.seed}')
    if args.workers is not None and args.workers < 1:
        raise spec.SweepInputError(f'--workers must be >= 1, got {args.workers}')
    if args.address is not None and args.engine != 'ray':
        raise spec.SweepInputError('--address needs --engine ray')
    path = pathlib.Path(args.scenario)
    scenario = load_scenario(path)
    base = yaml.safe_load(path.read_text())
    defaults = node_defaults()
    settings = ([spec.parse_set(t) for t in args.sets] + [spec.parse_vary(t) for t in args.vary]
                + [spec.parse_grid(t) for t in args.grid])
    spec.check_unique(settings)
    checked = []
    for setting in settings:
        option = '--' + setting.option
        spec.lookup(base, setting.key, defaults, option)
        if setting.option != 'set':
            setting = dataclasses.replace(
                setting, integer=spec.integer_target(base, setting.key, defaults))
        checked.append(setting)
    settings = checked
    _check_corners(base, path, settings, defaults)
    random = None
    if getattr(args, 'random_obstacles', None) is not None:
        random = spec.parse_random_obstacles(args.random_obstacles)

    rows = spec.make_rows(args.runs, args.seed, [s for s in settings if s.option != 'set'])
    seed_key = spec.parse_key('sim.seed')
    plans: dict[str, PlanTask] = {}
    tasks: list[RunTask] = []
    errors: dict[int, str] = {}
    scenarios: dict[int, dict] = {}
    for index, row in enumerate(rows):
        data = spec.apply(base, spec.row_settings(row, settings, seed_key), defaults)
        try:
            if random is not None:
                drawn = add_random_obstacles(data, path, random, args.seed, row.run)
                rows[index] = row = dataclasses.replace(
                    row, values={**row.values, 'random_obstacles': drawn})
            _, setups = _setups(data, path)
        except ValueError as exc:     # SweepInputError included: this row cannot run
            errors[row.run] = _one_line(exc)
            continue
        scenarios[row.run] = data
        layout = spec.layout_key(data)
        if layout not in plans:
            plans[layout] = PlanTask(layout, data, str(path))
        tasks.append(RunTask(row.run, row.seed, scenario.name, layout, setups))
    return Prepared(scenario.name, settings, rows, list(plans.values()), tasks, errors,
                    scenarios)


def add_random_obstacles(data: dict, path: pathlib.Path, random: spec.RandomObstacles,
                         seed: int, run: int) -> list[dict[str, Any]]:
    """Append row ``run``'s random obstacles to the scenario ``data``; return them.

    Placed along the first robot's reference of ``data`` (after the row's options), clear of
    its start pose, from :func:`wmr_bringup.sweep_spec.random_rng` (ValueError: a scenario
    the parser refuses, or obstacles that cannot be placed).
    """
    from wmr_planner.scenario import parse_scenario

    scenario = parse_scenario(data, path)
    robot = scenario.robot
    start = robot.initial_pose if robot.initial_pose is not None \
        else robot.reference.start_state
    reference = robot.reference

    def sample(t: float) -> Any:
        return np.asarray(reference.sample(t)[0], dtype=float).reshape(-1)[:3]

    drawn = random.draw(spec.random_rng(seed, run), sample, float(reference.duration),
                        [float(start[0]), float(start[1])],
                        float(robot.radius) + float(scenario.margin))
    data['obstacles'] = list(data.get('obstacles') or []) + drawn
    return drawn


def _text(value: Any) -> str:
    if value is None:
        return ''
    if isinstance(value, float):
        return repr(value)
    return str(value)


def result_columns(settings: Sequence[spec.Setting]) -> list[str]:
    """Return the results.csv header for these options."""
    varied = [s.key.text for s in settings if s.option != 'set']
    grid = ['grid_point'] if any(s.option == 'grid' for s in settings) else []
    return (['run', 'seed'] + grid + varied + list(SUMMARY_COLUMNS)
            + ['completed', 'total_collisions', 'plan_cost', 'plan_min_clearance', 'error']
            + list(WALL_COLUMNS))


def result_row(row: spec.Row, summary: dict[str, Any] | None, error: str | None
               ) -> dict[str, Any]:
    """One results.csv row from a run's summary (or its error)."""
    out: dict[str, Any] = {'run': row.run, 'seed': row.seed, 'grid_point': row.grid_point,
                           **row.values}
    summary = summary or {}
    for name in SUMMARY_COLUMNS:
        out[name] = summary.get(name)
    robots = summary.get('robots') or {}
    plan = summary.get('plan') or {}
    collisions = [r.get('collisions') for r in robots.values()]
    out.update(completed=bool(summary.get('completed', False)),
               total_collisions=(sum(int(c or 0) for c in collisions) if robots else None),
               plan_cost=plan.get('cost'), plan_min_clearance=plan.get('min_clearance'),
               error=error if error is not None else summary.get('error'),
               wall_time=summary.get('wall_time'), cpu_time=summary.get('cpu_time'),
               plan_solve_time=plan.get('solve_time'),
               worker=summary.get('worker'))
    return out


def write_results(path: pathlib.Path, columns: Sequence[str],
                  rows: Sequence[dict[str, Any]]) -> None:
    """Write results.csv, rows in run order."""
    with open(path, 'w', newline='') as stream:
        writer = csv.DictWriter(stream, columns, extrasaction='ignore')
        writer.writeheader()
        for row in sorted(rows, key=lambda r: r['run']):
            writer.writerow({k: _text(row.get(k)) for k in columns})


def _prepare_out(out: pathlib.Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name in ('results.csv', 'aggregates.csv', 'sweep.png', 'sweep.json'):
        if (out / name).exists():
            (out / name).unlink()
    if (out / 'runs').exists():
        shutil.rmtree(out / 'runs')
    (out / 'runs').mkdir()


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def execute(prepared: Prepared, out: pathlib.Path, engine: Any, progress: bool = False
            ) -> tuple[list[dict[str, Any]], bool]:
    """Run the tasks on ``engine``, writing per-run summaries; return (rows, interrupted)."""
    by_run = {row.run: row for row in prepared.rows}
    rows = [result_row(by_run[run], None, error) for run, error in prepared.row_errors.items()]
    for run, error in prepared.row_errors.items():
        summary = {'scenario': prepared.scenario_name, 'run': run, 'seed': by_run[run].seed,
                   'values': by_run[run].values, 'completed': False, 'error': error}
        (out / 'runs' / f'run_{run:06d}.json').write_text(json.dumps(summary, indent=1))
    bar = _Progress(len(prepared.tasks), progress)
    interrupted = False
    try:
        for task, summary in engine.run(prepared.plans, prepared.tasks):
            row = by_run[task.run]
            summary = dict(summary, values=row.values)
            (out / 'runs' / f'run_{task.run:06d}.json').write_text(
                json.dumps(_json_safe(summary), indent=1) + '\n')
            rows.append(result_row(row, summary, None))
            bar.update()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    return rows, interrupted


def write_outputs(out: pathlib.Path, prepared: Prepared, rows: list[dict[str, Any]],
                  info: dict[str, Any]) -> list[dict[str, Any]]:
    """Write results.csv, aggregates.csv, sweep.png and sweep.json; return the aggregates."""
    write_results(out / 'results.csv', result_columns(prepared.settings), rows)
    varied = []
    for s in prepared.settings:
        if s.option == 'grid':
            varied.append({'key': s.key.text, 'option': 'grid', 'lo': s.lo, 'hi': s.hi,
                           'values': s.grid_values()})
        elif s.option == 'vary':
            varied.append({'key': s.key.text, 'option': 'vary', 'lo': s.lo, 'hi': s.hi})
    aggregates = aggregate(read_results(out / 'results.csv'), varied)
    write_aggregates(out / 'aggregates.csv', aggregates)
    plot_sweep(out / 'sweep.png', aggregates,
               f'{prepared.scenario_name}: {len(rows)} runs')
    info = dict(info, varied=varied,
                set={s.key.text: s.value for s in prepared.settings if s.option == 'set'})
    (out / 'sweep.json').write_text(json.dumps(_json_safe(info), indent=2) + '\n')
    return aggregates


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit code."""
    args = build_parser().parse_args(argv)
    from wmr_bringup.sweep_engines import EngineError, make_engine
    from wmr_planner.scenario import ScenarioError

    out = pathlib.Path(args.out).resolve()
    try:
        prepared = prepare(args)
    except (spec.SweepInputError, ScenarioError) as exc:
        print(f'sweep: {_one_line(exc)}', file=sys.stderr)
        return 2
    try:
        engine = make_engine(args.engine, args.workers, args.address)
    except EngineError as exc:
        print(f'sweep: {_one_line(exc)}', file=sys.stderr)
        return 2
    try:
        _prepare_out(out)
    except OSError as exc:
        engine.close()
        print(f'sweep: cannot prepare {out}: {exc}', file=sys.stderr)
        return 2
    total = len(prepared.rows)
    print(f'sweep: {prepared.scenario_name}: {total} runs, {len(prepared.plans)} layout(s), '
          f'engine {engine.name} ({engine.workers} worker(s)), output in {out}', flush=True)
    blind = sum(1 for task in prepared.tasks
                if any(not known for setup in task.setups for known in setup.known))
    if blind:
        print(f'sweep: {blind} run(s) have unannounced obstacles (known: false): this loop has '
              'no LiDAR, tracker or replanning, so the planner and the safety filter never '
              'learn of them (blind runs; run_scenario.py runs them with perception)',
              flush=True)
    started = time.monotonic()
    try:
        rows, interrupted = execute(prepared, out, engine, progress=sys.stderr.isatty())
    finally:
        engine.close()
    wall = time.monotonic() - started
    failed = sum(1 for r in rows if r.get('error'))
    collided = sum(1 for r in rows if (r.get('total_collisions') or 0) > 0)
    info = {'scenario': str(pathlib.Path(args.scenario).resolve()), 'runs': total,
            'completed_runs': len(rows) - failed, 'failed_runs': failed, 'seed': args.seed,
            'runs_per_point': args.runs, 'engine': engine.name, 'workers': engine.workers,
            'address': args.address, 'layouts': len(prepared.plans), 'wall_time': wall,
            'runs_per_minute': 60.0 * len(rows) / wall if wall > 0 else None,
            'interrupted': interrupted, 'cpu_count': os.cpu_count(),
            'random_obstacles': args.random_obstacles,
            'ray_node_ip': getattr(engine, 'node_ip', None)}
    write_outputs(out, prepared, rows, info)
    print(f'sweep: {len(rows)} of {total} runs in {wall:.1f} s '
          f'({60.0 * len(rows) / max(wall, 1e-9):.0f} runs/min); collisions in {collided} '
          f'run(s); {failed} failed', flush=True)
    print(f'sweep: results {out / "results.csv"}')
    print(f'sweep: figure  {out / "sweep.png"}')
    if interrupted:
        print('sweep: interrupted; the finished runs are written', file=sys.stderr)
        return 130
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
