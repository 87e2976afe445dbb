"""The two-command setup: up to date after a run, self-contained in .venv, repeatable."""

import os
import pathlib
import re
import shutil
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
VENV = ROOT / '.venv'
EXECUTABLES = {'wmr_sim': ['sim_node'], 'wmr_planner': ['planner_node', 'plan'],
               'wmr_safety': ['safety_filter_node'], 'wmr_perception': ['obstacle_tracker'],
               'wmr_etc_controller': ['controller_node']}


def test_second_setup_rebuilds_nothing():
    """After make test has set up, make considers every setup target up to date."""
    stamps = sorted(VENV.glob('.stamp-*'))
    assert [s.name for s in stamps] == ['.stamp-deps', '.stamp-interfaces', '.stamp-packages',
                                        '.stamp-tf2-msgs', '.stamp-venv']
    before = {s: s.stat().st_mtime_ns for s in stamps}
    question = subprocess.run(['make', '--question', 'setup'], cwd=ROOT, capture_output=True)
    assert question.returncode == 0, 'make --question setup: something would be rebuilt'
    run = subprocess.run(['make', 'setup'], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert 'cmake' not in run.stdout and 'pip' not in run.stdout, run.stdout
    assert {s: s.stat().st_mtime_ns for s in stamps} == before


def test_imports_need_no_sourcing():
    """Import rclpy and the project's messages from a bare environment (no ROS variables)."""
    env = {'PATH': '/usr/bin:/bin', 'HOME': os.environ.get('HOME', '/tmp')}
    code = 'import rclpy, wmr_interfaces.msg, wmr_interfaces.srv, nav_msgs.msg; print(1)'
    result = subprocess.run([str(VENV / 'bin' / 'python'), '-c', code], env=env,
                            capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.strip() == '1', result.stderr


def test_wheel_cmake_exports_repaired_inside_venv_only():
    """No exported CMake file in the venv still names the wheel build machine's paths."""
    foreign = re.compile(r'/opt/python/cp3\d+')
    offenders = [p for p in (VENV / 'share').glob('*/cmake/*.cmake')
                 if foreign.search(p.read_text(errors='replace'))]
    assert offenders == []


def test_executables_installed_where_ros2_run_and_path_find_them():
    for package, names in EXECUTABLES.items():
        for name in names:
            assert (VENV / 'lib' / package / name).is_file(), (package, name)
            assert os.access(VENV / 'bin' / name, os.X_OK), name


def test_missing_build_tools_are_named_with_their_debian_packages(tmp_path):
    """Without cmake and a compiler, setup stops before doing anything and says what to install."""
    bin_dir = tmp_path / 'bin'
    bin_dir.mkdir()
    for tool in ('sh', 'tr', 'sort', 'sed', 'make'):
        found = shutil.which(tool)
        if found:
            (bin_dir / tool).symlink_to(found)
    result = subprocess.run(['sh', str(ROOT / 'tools' / 'check_tools.sh'), sys.executable],
                            env={'PATH': str(bin_dir)}, capture_output=True, text=True)
    assert result.returncode == 1
    assert 'missing: cmake C-compiler C++-compiler' in result.stderr, result.stderr
    assert 'sudo apt install build-essential cmake' in result.stderr, result.stderr


def test_all_build_tools_present_passes_the_check():
    result = subprocess.run(['sh', str(ROOT / 'tools' / 'check_tools.sh'), sys.executable],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith('setup: using Python 3.')
