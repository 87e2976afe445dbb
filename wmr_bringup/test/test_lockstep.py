"""``run_scenario.py --lockstep`` (issue 14 item 1): same seed, same run; as fast as the nodes.

Fig. 1 with odometry noise (so that the seed matters), three runs: seeds 7 (as processes), 7
and 8 (in one process, ``--single-process``). The oracles: the controller's own bag (what it
published, recorded by itself, lossless) of the two runs with seed 7 is identical field by
field, wall-time fields aside, though one ran as processes and one in one process; the
recorded odometry and ground truth agree wherever both runs have a sample of the same stamp;
seed 8 gives other odometry; and the figures agree with the ROS-free sweep of the same scenario
(same cores, no ROS), events within 5 %. The recorder is not part of the handshake, yet its
bag is lossless: every odometry and ground-truth tick (consecutive stamps), and every command,
event and critic update of the controller's own bag. Replanning stays on (issue 23 item 2):
the planner is in the handshake (``lockstep: true``, the sims wait for its reports,
``lockstep_planner``), and the plans of the two runs with seed 7 are identical too, wall-time
fields (``solve_time``) aside.
"""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import yaml

from wmr_bag.summary import load_run

REPO = pathlib.Path(__file__).resolve().parents[2]
RUN_SCENARIO = REPO / 'bringup_scripts' / 'run_scenario.py'
FIG1 = REPO / 'bringup_scripts' / 'scenarios' / 'fig1.yaml'
NOISE = 0.002


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp('lockstep')
    data = yaml.safe_load(FIG1.read_text())
    data['sim'] = {'noise_std_xy': NOISE}
    scenario = base / 'fig1_noisy.yaml'
    scenario.write_text(yaml.safe_dump(data))
    env = dict(os.environ)
    env.pop('ROS_DOMAIN_ID', None)          # run_scenario leases a domain of its own
    out = {}
    # Run a as processes, b and c in one process (``--single-process``): the same seed gives
    # the same run in either layout, and one process costs half the CPU.
    for name, seed, layout in (('a', 7, []), ('b', 7, ['--single-process']),
                               ('c', 8, ['--single-process'])):
        proc = subprocess.run([sys.executable, str(RUN_SCENARIO), str(scenario), '--out',
                               str(base / name), '--lockstep', '--seed', str(seed), '--no-figure',
                               *layout],
                              env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out[name] = base / name
    return scenario, out


def _events(run_dir):
    return load_run(run_dir / 'controller_bags' / 'fig1')


def test_same_seed_same_events_and_commands(runs):
    _, out = runs
    a, b = _events(out['a']), _events(out['b'])
    assert a.event_time.size > 20
    assert a.event_reason == b.event_reason
    for field in ('event_time', 'event_dt', 'event_u', 'event_error', 'event_h'):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert len(a.critic_weights) == len(b.critic_weights)
    for wa, wb in zip(a.critic_weights, b.critic_weights):
        assert np.array_equal(wa, wb)


def test_same_seed_same_odometry_other_seed_other_odometry(runs):
    _, out = runs
    a, b, c = (load_run(out[k] / 'bag') for k in 'abc')
    for run in (a, b, c):
        assert run.odom_t.size > 1500          # most samples reached the recorder

    def common(x, y, series, stamps):
        ta, tb = getattr(x, stamps), getattr(y, stamps)
        both, ia, ib = np.intersect1d(ta, tb, return_indices=True)
        return both, getattr(x, series)[ia], getattr(y, series)[ib]

    stamps, pa, pb = common(a, b, 'odom', 'odom_t')
    assert stamps.size > 1500
    assert np.array_equal(pa, pb)
    stamps, ga, gb = common(a, b, 'truth', 'truth_t')
    assert stamps.size > 1500 and np.array_equal(ga, gb)
    _, pa, pc = common(a, c, 'odom', 'odom_t')
    # Seed 8 draws other noise: the poses differ by about the noise, not bit for bit.
    assert np.median(np.abs(pa[:, 0] - pc[:, 0])) > 0.1 * NOISE


def _payloads(bag_dir, topic):
    from mcap.reader import make_reader

    found = []
    for path in sorted(pathlib.Path(bag_dir).glob('*.mcap')):
        with open(path, 'rb') as stream:
            for _, channel, message in make_reader(stream).iter_messages():
                if channel.topic == topic:
                    found.append((message.publish_time, message.data))
    return [data for _, data in sorted(found)]


def test_replanning_stays_on_with_the_planner_in_the_handshake(runs):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores

    _, out = runs
    params = out['a'] / 'params'
    planner = yaml.safe_load((params / 'fig1_planner_node.yaml').read_text())
    sim = yaml.safe_load((params / 'fig1_sim_node.yaml').read_text())
    values = planner['/**']['ros__parameters']
    assert values['lockstep'] is True and values.get('replan_on_change', True) is True
    assert sim['/**']['ros__parameters']['lockstep_planner'] is True

    def plans(name):
        rows = []
        with AnyReader([out[name] / 'bag'],
                       default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            for connection, _, raw in reader.messages():
                if connection.topic == '/wmr/trajectory':
                    msg = reader.deserialize(raw, connection.msgtype)
                    rows.append((msg.header.stamp.sec, msg.header.stamp.nanosec,
                                 msg.reference_time, list(msg.x), list(msg.y), list(msg.v),
                                 list(msg.omega), msg.cost, msg.iterations))
        return rows

    first = plans('a')
    assert first and first == plans('b')


def test_the_recorders_bag_has_every_message(runs):
    _, out = runs
    for name in 'abc':
        bag, own = out[name] / 'bag', out[name] / 'controller_bags' / 'fig1'
        run = load_run(bag)
        for stamps in (run.odom_t, run.truth_t):        # every physics tick, no gap
            ticks = np.unique(np.round(stamps / 0.01).astype(int))
            assert ticks.size > 2000 and np.array_equal(
                ticks, np.arange(ticks[0], ticks[0] + ticks.size)), (name, ticks.size)
        commands = _payloads(own, '/cmd_vel')
        assert len(commands) > 20
        assert _payloads(bag, '/cmd_vel') == commands, name
        for topic in ('/wmr/events', '/wmr/critic'):
            assert len(_payloads(bag, topic)) == len(_payloads(own, topic)) > 20, (name, topic)
        assert np.array_equal(run.event_time, _events(out[name]).event_time), name
        summary = json.loads((out[name] / 'summary.json').read_text())
        assert not [p for p in summary['problems'] if 'gap' in p], summary['problems']


def test_lockstep_summary_and_the_sweep_agree(runs, tmp_path):
    scenario, out = runs
    summary = json.loads((out['a'] / 'summary.json').read_text())
    assert summary['completed'] and summary['lockstep']
    assert summary['tracking_wall_time'] > 0.0
    assert summary['collisions'] == 0
    from wmr_bringup import sweep
    assert sweep.main([str(scenario), '--runs', '1', '--workers', '1', '--seed', '7',
                       '--set', 'sim.seed=7', '--out', str(tmp_path / 'sweep')]) == 0
    row = (tmp_path / 'sweep' / 'results.csv').read_text().splitlines()
    header, values = row[0].split(','), row[1].split(',')
    swept = dict(zip(header, values))
    events = _events(out['a']).event_time.size
    assert abs(events - int(swept['events'])) <= 0.05 * int(swept['events']) + 1
    assert float(summary['rms_tracking_error']) == pytest.approx(
        float(swept['rms_tracking_error']), rel=0.2)
