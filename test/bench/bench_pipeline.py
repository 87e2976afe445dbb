"""Benchmark of the whole pipeline (run_scenario.py): sustained real-time factor, robots at once.

Run: ``.venv/bin/python test/bench/bench_pipeline.py [--scenario S.yaml]
[--factors 1,2,3,5,10,20] [--robots 1,2,4,8] [--layouts processes,single]
[--sections rtf,robots,sweep,lockstep] [--executor single|events] [--sweep-runs 200]
[--sweep-workers 1,2] [--keep DIR]``.

1. Real-time factor. The scenario (default Fig. 1) runs through ``run_scenario.py
   --real-time-factor K`` (K = 1 on the wall clock, K > 1 on sim time from the simulator's
   /clock). Per K: the achieved sim/wall ratio while tracking (tracked sim duration over the
   wall time from "all controllers tracking" to "all done"), the share of odometry samples the
   controller processed, events, RMS and final tracking error, min h_cbf, collisions, exit
   code. The sustained K is the largest K at which the run completes cleanly, sim time keeps
   >= 90 % of K, and tracking quality holds: no collision, min h_cbf > 0, final error < 5 cm,
   RMS error <= max(2 x the K = 1 value, 1 cm), controller processed >= 95 % of the samples.
2. Robots at once. ``--robots N`` copies of the scenario on the wall clock (100 Hz odometry
   and control), in each layout of ``--layouts``: three processes per robot, or every node
   in one process (``--single-process``). Per N: per-robot odometry rate in the bag (ticks
   over the tracked duration), the slowest controller's processed rate (from its "trajectory
   done: ... in M samples" log line), the worst final error, whether every robot completed,
   sim re-anchor warnings while the robots tracked (the sim dropping time because it fell
   behind). ``--executor`` picks the container's executor in the one-process layout
   (``WMR_CONTAINER_EXECUTOR``; default: the container's own choice). N holds when all
   complete, every controller processes >= 95 Hz, final errors < 5 cm, RMS errors <= 1 cm,
   no collision and no re-anchoring.
3. Sweep throughput (``--sections sweep``). ``bringup_scripts/sweep.py`` runs the scenario
   ``--sweep-runs`` times on the ROS-free closed loop with the local pool of K workers, for
   each K of ``--sweep-workers``: closed-loop runs per minute of wall time (planning and
   start-up included, the figure issue 14 asks >= 200 of for Fig. 1), the median wall and CPU
   seconds of one run, and runs per CPU-minute (what an idle machine would give per core).
4. Lockstep (``--sections lockstep``): ``run_scenario.py --lockstep``, in processes and in one
   process: the real-time factor (the tracked sim duration over ``tracking_wall_time``),
   events, samples in the bag, RMS error, and whether the bag is complete (no odometry or
   physics gap among the summary's problems).

Also printed per run: total wall time, CPU seconds the run used (all its processes) and the
1-minute load average before it (other work on the machine shares the 2 cores). Figures depend
on the machine and what else runs; no assertion is made.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[2]
RUN_SCENARIO = REPO / 'bringup_scripts' / 'run_scenario.py'
SWEEP = REPO / 'bringup_scripts' / 'sweep.py'
DEFAULT_SCENARIO = REPO / 'bringup_scripts' / 'scenarios' / 'fig1.yaml'
DONE = re.compile(r'trajectory done: (\d+) events in (\d+) samples')
LOG_LINE = re.compile(r'^\[\w+\] \[([\d.]+)\] (.*)$', re.MULTILINE)
NODE_LOGGER = re.compile(r'^\[\w+\] \[[\d.]+\] \[([\w.]+)\]: ')


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _node_logs(out: pathlib.Path, kind: str) -> list[tuple[str, str]]:
    """``(robot, log text)`` of every ``kind`` node ('controller_node', 'sim_node').

    Processes: one file per node, ``<robot>.<kind>.log``. One process (--single-process): the
    lines of ``nodes.log`` whose logger is ``<robot>.<kind>`` (``<kind>`` for a robot without
    a namespace, named after the run's only robot).
    """
    logs = out / 'logs'
    found = [(p.name.split('.')[0], p.read_text(errors='replace'))
             for p in logs.glob(f'*.{kind}.log')]
    if (logs / 'nodes.log').exists():
        per: dict[str, list[str]] = {}
        for line in (logs / 'nodes.log').read_text(errors='replace').splitlines():
            match = NODE_LOGGER.match(line)
            if match and match.group(1).split('.')[-1] == kind:
                robot = match.group(1).rsplit('.', 1)[0] if '.' in match.group(1) else ''
                per.setdefault(robot, []).append(line)
        found += [(robot, '\n'.join(lines)) for robot, lines in per.items()]
    return found


def run_once(scenario: pathlib.Path, out: pathlib.Path, factor: float = 1.0,
             robots: int | None = None, timeout: float = 600.0,
             single_process: bool = False, lockstep: bool = False,
             executor: str | None = None) -> dict:
    """Run run_scenario.py once; return its figures (see the module docstring)."""
    args = [sys.executable, str(RUN_SCENARIO), str(scenario), '--out', str(out),
            '--real-time-factor', repr(float(factor))]
    if robots is not None:
        args += ['--robots', str(robots)]
    if single_process:
        args.append('--single-process')
    if lockstep:
        args.append('--lockstep')
    env = dict(os.environ)
    env.pop('ROS_DOMAIN_ID', None)          # run_scenario leases a free domain of its own
    if executor:
        env['WMR_CONTAINER_EXECUTOR'] = executor
    load = os.getloadavg()[0]
    cpu0, t0 = _children_cpu(), time.monotonic()
    try:
        proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=timeout)
        code, stderr = proc.returncode, proc.stderr
    except subprocess.TimeoutExpired:
        code, stderr = None, 'timeout'
    wall, cpu = time.monotonic() - t0, _children_cpu() - cpu0
    row = {'factor': factor, 'robots': robots or 1, 'exit_code': code, 'wall_total': wall,
           'cpu': cpu, 'load_before': load, 'stderr_tail': stderr.strip().splitlines()[-3:]}
    summary_path = out / 'summary.json'
    if not summary_path.exists():
        return row
    summary = json.loads(summary_path.read_text())
    per_robot = summary.get('robots', {})
    row['wall_tracking'] = summary.get('wall_time')
    processed = {}
    window = [math.inf, -math.inf]        # log times from the first start to the last done
    only = next(iter(per_robot), '') if len(per_robot) == 1 else ''
    for robot, text in _node_logs(out, 'controller_node'):
        match = DONE.search(text)
        if match:
            processed[robot or only] = int(match.group(2))
        for stamp, line in LOG_LINE.findall(text):
            if 'tracking a' in line:
                window[0] = min(window[0], float(stamp))
            elif 'trajectory done' in line:
                window[1] = max(window[1], float(stamp))
    # The sim dropping time while the robots track (start-up hiccups do not count).
    reanchors = 0
    for _robot, text in _node_logs(out, 'sim_node'):
        reanchors += sum(1 for stamp, line in LOG_LINE.findall(text)
                         if 'off the node clock' in line
                         and window[0] <= float(stamp) <= window[1])
    robots_rows = []
    for name, s in per_robot.items():
        duration = s.get('duration') or float('nan')
        robots_rows.append({
            'name': name, 'ticks': s.get('ticks'), 'events': s.get('events'),
            'duration': duration, 'odom_rate': (s.get('ticks') or 0) / duration,
            'processed': processed.get(name),
            'control_rate': (processed.get(name) or 0) / duration,
            'rms': s.get('rms_tracking_error'), 'final': s.get('final_tracking_error'),
            'min_h_cbf': s.get('min_h_cbf'), 'collisions': s.get('collisions')})
    row['per_robot'] = robots_rows
    row['reanchors'] = reanchors
    row['gaps'] = sum(1 for s in per_robot.values() for text in s.get('problems', [])
                      if 'gap of' in text)
    first = robots_rows[0] if robots_rows else {}
    if row['wall_tracking'] and first.get('duration'):
        row['achieved'] = first['duration'] / row['wall_tracking']
    return row


def _quality(row: dict, rms_limit: float) -> tuple[bool, str]:
    """Tell whether a run holds the tracking quality; the first reason it does not."""
    if row['exit_code'] != 0:
        return False, f"exit {row['exit_code']}"
    for r in row['per_robot']:
        if r['collisions']:
            return False, f"{r['name']}: collision"
        if r['min_h_cbf'] is None or r['min_h_cbf'] <= 0.0:
            return False, f"{r['name']}: lane left (min h_cbf {r['min_h_cbf']})"
        if r['final'] is None or r['final'] >= 0.05:
            return False, f"{r['name']}: final error {r['final']}"
        if r['rms'] is None or r['rms'] > rms_limit:
            return False, f"{r['name']}: RMS {1e3 * r['rms']:.1f} mm > {1e3 * rms_limit:.1f}"
        if not r['processed'] or r['processed'] < 0.95 * r['ticks']:
            return False, f"{r['name']}: controller processed {r['processed']}/{r['ticks']}"
    return True, ''


def _mm(value):
    return '   n/a' if value is None else f'{1e3 * value:6.1f}'


def section_rtf(scenario, factors, work) -> None:
    """Print the real-time factor table."""
    print(f'\n1. Real-time factor: {scenario.name} through run_scenario.py --real-time-factor K')
    print(f"{'K':>6} {'achieved':>8} {'odom ok':>7} {'events':>6} {'RMS mm':>6} "
          f"{'final mm':>8} {'min h':>6} {'coll':>4} {'exit':>4} {'wall s':>6} {'CPU s':>6} "
          f"{'load':>5}  verdict")
    rms_ref = None
    sustained = None
    failures = 0
    for k in factors:
        row = run_once(scenario, work / f'rtf_{k:g}', k)
        r = (row.get('per_robot') or [{}])[0]
        if rms_ref is None and r.get('rms') is not None:
            rms_ref = r['rms']
        limit = max(2.0 * (rms_ref or 0.005), 0.01)
        ok, why = _quality(row, limit) if row.get('per_robot') else (False, 'no summary')
        achieved = row.get('achieved')
        if ok and achieved is not None and achieved < 0.9 * k:
            ok, why = False, f'sim time only x{achieved:.2f}'
        processed = (r.get('processed') or 0) / r['ticks'] if r.get('ticks') else None
        print(f"{k:6g} {achieved or float('nan'):8.2f} "
              f"{'n/a' if processed is None else f'{100 * processed:5.1f}%':>7} "
              f"{r.get('events', 'n/a')!s:>6} {_mm(r.get('rms'))} {_mm(r.get('final')):>8} "
              f"{_mm(r.get('min_h_cbf'))} {r.get('collisions', 'n/a')!s:>4} "
              f"{row['exit_code']!s:>4} {row['wall_total']:6.1f} {row['cpu']:6.1f} "
              f"{row['load_before']:5.2f}  {'holds' if ok else 'FAILS: ' + why}", flush=True)
        if ok:
            sustained, failures = k, 0
        else:
            failures += 1
            if failures >= 2:
                break
    print(f'sustained real-time factor: {sustained}')


def section_robots(scenario, counts, work, single_process: bool = False,
                   executor: str | None = None) -> int | None:
    """Print the robots-at-once table of one layout; return the most robots that hold."""
    layout = 'one process (--single-process)' if single_process else 'processes'
    if single_process and executor:
        layout += f', {executor} executor'
    print(f'\n2. Robots at once at real time: {scenario.name} with --robots N (wall clock), '
          f'{layout}')
    print(f"{'N':>3} {'odom Hz min':>11} {'ctrl Hz min':>11} {'final mm max':>12} "
          f"{'RMS mm max':>10} {'done':>5} {'re-anchor':>9} {'exit':>4} {'wall s':>6} "
          f"{'CPU s':>6} {'load':>5}  verdict")
    best = None
    for n in counts:
        row = run_once(scenario, work / f"robots_{n}{'_single' if single_process else ''}",
                       1.0, n, single_process=single_process,
                       executor=executor if single_process else None)
        robots = row.get('per_robot') or []
        done = sum(1 for r in robots if r['processed'])
        ok, why = _quality(row, 0.01) if robots else (False, 'no summary')
        if ok and min(r['control_rate'] for r in robots) < 95.0:
            ok, why = False, 'control below 95 Hz'
        if ok and row['reanchors']:
            ok, why = False, f"sim re-anchored {row['reanchors']} times"

        def worst(key, pick):
            values = [r[key] for r in robots if r[key] is not None]
            return pick(values) if values else None

        odom = worst('odom_rate', min)
        ctrl = worst('control_rate', min)
        print(f"{n:3d} {odom or float('nan'):11.1f} {ctrl or float('nan'):11.1f} "
              f"{_mm(worst('final', max)):>12} {_mm(worst('rms', max)):>10} "
              f"{f'{done}/{n}':>5} {row.get('reanchors', 'n/a')!s:>9} {row['exit_code']!s:>4} "
              f"{row['wall_total']:6.1f} {row['cpu']:6.1f} {row['load_before']:5.2f}  "
              f"{'holds' if ok else 'FAILS: ' + why}", flush=True)
        if ok:
            best = n
        else:
            break
    print(f'robots at once at real time with 100 Hz control ({layout}): {best}')
    return best


def section_lockstep(scenario, work, repeats: int = 2) -> None:
    """Print the lockstep table: real-time factor per layout (tracked sim time over wall)."""
    print(f'\n4. Lockstep: {scenario.name} through run_scenario.py --lockstep (one robot)')
    print(f"{'layout':>14} {'factor':>6} {'track s':>7} {'events':>6} {'ticks':>5} "
          f"{'RMS mm':>6} {'coll':>4} {'bag':>8} {'exit':>4} {'wall s':>6} {'CPU s':>6} "
          f"{'load':>5}")
    for single in (False, True):
        for k in range(repeats):
            row = run_once(scenario, work / f"lockstep_{'single' if single else 'multi'}_{k}",
                           single_process=single, lockstep=True)
            r = (row.get('per_robot') or [{}])[0]
            track = row.get('wall_tracking')
            factor = (r.get('duration') or float('nan')) / track if track else float('nan')
            print(f"{'one process' if single else 'processes':>14} {factor:6.1f} "
                  f"{track or float('nan'):7.2f} {r.get('events', 'n/a')!s:>6} "
                  f"{r.get('ticks', 'n/a')!s:>5} {_mm(r.get('rms'))} "
                  f"{r.get('collisions', 'n/a')!s:>4} "
                  f"{'complete' if row.get('gaps') == 0 else str(row.get('gaps')) + ' gaps':>8} "
                  f"{row['exit_code']!s:>4} {row['wall_total']:6.1f} {row['cpu']:6.1f} "
                  f"{row['load_before']:5.2f}", flush=True)


def section_sweep(scenario, runs, workers, work) -> None:
    """Print the sweep throughput table."""
    import csv
    import statistics

    print(f'\n3. Sweep throughput: {scenario.name}, {runs} runs of bringup_scripts/sweep.py '
          '(local pool)')
    print(f"{'K':>3} {'runs/min':>8} {'run wall s':>10} {'run CPU s':>9} {'runs/CPU-min':>12} "
          f"{'failed':>6} {'exit':>4} {'wall s':>6} {'load':>5}")
    for k in workers:
        out = work / f'sweep_{k}'
        load = os.getloadavg()[0]
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, str(SWEEP), str(scenario), '--runs', str(runs),
                               '--out', str(out), '--workers', str(k),
                               '--vary', 'controller.alpha=1.1:2.0'],
                              capture_output=True, text=True, timeout=3600)
        wall = time.monotonic() - t0
        if not (out / 'results.csv').exists():
            print(f'{k:3d} failed: exit {proc.returncode}: {proc.stderr.strip()[-200:]}')
            continue
        with open(out / 'results.csv', newline='') as stream:
            rows = list(csv.DictReader(stream))
        walls = [float(r['wall_time']) for r in rows if r['wall_time']]
        cpus = [float(r['cpu_time']) for r in rows if r['cpu_time']]
        failed = sum(1 for r in rows if r['error'])
        cpu = statistics.median(cpus) if cpus else float('nan')
        print(f'{k:3d} {60.0 * len(rows) / wall:8.0f} {statistics.median(walls):10.3f} '
              f'{cpu:9.3f} {60.0 / cpu:12.0f} {failed:6d} {proc.returncode:4d} {wall:6.1f} '
              f'{load:5.2f}', flush=True)


def main(argv=None) -> int:
    """Run the benchmark sections; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', type=pathlib.Path, default=DEFAULT_SCENARIO)
    parser.add_argument('--factors', default='1,2,3,5,10,20',
                        help='real-time factors to try, in order (default 1,2,3,5,10,20)')
    parser.add_argument('--robots', default='1,2,4,8',
                        help='robot counts to try, in order (default 1,2,4,8)')
    parser.add_argument('--sections', default='rtf,robots',
                        help='comma-separated: rtf, robots, sweep, lockstep (default '
                             'rtf,robots)')
    parser.add_argument('--layouts', default='processes,single',
                        help='layouts of the robots section: processes (three per robot), '
                             'single (--single-process) or both (default both)')
    parser.add_argument('--executor', choices=('single', 'events'), default=None,
                        help="the container's executor in the robots section's one-process "
                             "layout (default: the container's choice, single at real time)")
    parser.add_argument('--sweep-runs', type=int, default=200,
                        help='runs of the sweep section (default 200)')
    parser.add_argument('--sweep-workers', default='1,2',
                        help='pool sizes of the sweep section (default 1,2)')
    parser.add_argument('--keep', type=pathlib.Path, default=None, metavar='DIR',
                        help='keep the runs in DIR (default: a temporary directory)')
    options = parser.parse_args(argv)
    work = options.keep or pathlib.Path(tempfile.mkdtemp(prefix='bench_pipeline_'))
    work.mkdir(parents=True, exist_ok=True)
    print(f'bench_pipeline: {os.cpu_count()} CPUs, load average '
          + ' '.join(f'{v:.2f}' for v in os.getloadavg()) + f'; runs in {work}')
    try:
        sections = options.sections.split(',')
        if 'rtf' in sections:
            section_rtf(options.scenario, [float(v) for v in options.factors.split(',')], work)
        if 'robots' in sections:
            counts = [int(v) for v in options.robots.split(',')]
            best = {layout: section_robots(options.scenario, counts, work,
                                           single_process=layout == 'single',
                                           executor=options.executor)
                    for layout in options.layouts.split(',')}
            print('robots at once per layout: '
                  + ', '.join(f'{k} {v}' for k, v in best.items()))
        if 'lockstep' in sections:
            section_lockstep(options.scenario, work)
        if 'sweep' in sections:
            section_sweep(options.scenario, options.sweep_runs,
                          [int(v) for v in options.sweep_workers.split(',')], work)
    finally:
        if options.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    print('load average after: ' + ' '.join(f'{v:.2f}' for v in os.getloadavg()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
