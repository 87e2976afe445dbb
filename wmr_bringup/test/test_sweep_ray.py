"""The sweep on Ray (issue 14 item 3): a local Ray instance on the loopback interface.

Proves that the runs executed in Ray worker processes, from the packages the job's runtime_env
shipped (``py_modules``), and that the table equals the local engine's for the same seeds,
wall-time columns aside.
"""

import csv
import json
import os
import pathlib

import pytest

from wmr_bringup import sweep

ray = pytest.importorskip('ray')

REPO = pathlib.Path(__file__).resolve().parents[2]
FIG1 = REPO / 'bringup_scripts' / 'scenarios' / 'fig1.yaml'
OPTIONS = ['--runs', '2', '--seed', '5', '--set', 'sim.noise_std_xy=0.003',
           '--grid', 'obstacles[0].y=0.1:0.2:2']


def _table(out):
    with open(out / 'results.csv', newline='') as stream:
        return list(csv.DictReader(stream))


def test_ray_runs_in_workers_and_gives_the_local_table(tmp_path):
    assert not ray.is_initialized()
    code = sweep.main([str(FIG1), *OPTIONS, '--out', str(tmp_path / 'ray'),
                       '--engine', 'ray', '--workers', '2'])
    assert code == 0
    assert not ray.is_initialized()          # the engine shut its instance down
    code = sweep.main([str(FIG1), *OPTIONS, '--out', str(tmp_path / 'local'),
                       '--workers', '1'])
    assert code == 0
    on_ray, local = _table(tmp_path / 'ray'), _table(tmp_path / 'local')
    assert len(on_ray) == 4
    # Every row ran in a Ray worker: a worker id, not this process.
    assert all(r['worker'].startswith('ray:') for r in on_ray), on_ray
    assert all(r['worker'] == f'pid:{os.getpid()}' for r in local)
    for row in on_ray:
        summary = json.loads((tmp_path / 'ray' / 'runs' / f"run_{int(row['run']):06d}.json")
                             .read_text())
        # ... and from the copy of wmr_bringup the runtime_env shipped, not the source tree.
        code_dir = pathlib.Path(summary['worker_code'])
        assert 'runtime_resources' in code_dir.parts or 'py_modules_files' in str(code_dir)
        assert REPO not in code_dir.parents
    info = json.loads((tmp_path / 'ray' / 'sweep.json').read_text())
    assert info['layouts'] == 2
    assert info['ray_node_ip'] == '127.0.0.1'      # the local instance is on loopback only

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in sweep.WALL_COLUMNS} for r in rows]

    assert strip(on_ray) == strip(local)
    assert len({r['rms_tracking_error'] for r in on_ray}) == 4
