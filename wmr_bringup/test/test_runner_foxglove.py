"""run_scenario.py --foxglove: a port in use or a missing foxglove-sdk is exit 2, nothing runs."""

import pathlib
import socket
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
RUN_SCENARIO = ROOT / 'bringup_scripts' / 'run_scenario.py'
FIG1 = ROOT / 'bringup_scripts' / 'scenarios' / 'fig1.yaml'


def test_port_in_use_is_exit_2_before_anything_starts(tmp_path):
    with socket.socket() as busy:
        busy.bind(('127.0.0.1', 0))
        busy.listen()
        port = busy.getsockname()[1]
        result = subprocess.run([sys.executable, str(RUN_SCENARIO), str(FIG1), '--out',
                                 str(tmp_path / 'run'), '--foxglove', str(port)],
                                capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert f'port {port}' in result.stderr and 'in use' in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / 'run').exists()


def test_missing_foxglove_sdk_names_the_install_command(tmp_path):
    code = ('import sys; sys.modules["foxglove"] = None\n'
            'from wmr_bringup.runner import main\n'
            f'sys.exit(main([{str(FIG1)!r}, "--out", {str(tmp_path / "run")!r}, '
            '"--foxglove", "0"]))')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 2, result.stderr
    assert 'foxglove-sdk' in result.stderr and 'pip install' in result.stderr
    assert not (tmp_path / 'run').exists()
