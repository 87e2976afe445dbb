"""The packages are standard ament packages: a colcon workspace builds and runs them.

This is what a user of an apt install of ROS 2 Jazzy does (``colcon build`` in a workspace,
``source install/setup.sh``); here the venv's ROS 2 wheels stand in for /opt/ros/jazzy as the
underlay (the same role: AMENT_PREFIX_PATH and CMAKE_PREFIX_PATH point at it).
"""

import os
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
VENV = pathlib.Path(sys.prefix)
PACKAGES = ['wmr_interfaces', 'wmr_common', 'wmr_bag', 'wmr_sim', 'wmr_planner',
            'wmr_safety', 'wmr_perception', 'wmr_etc_controller', 'wmr_bringup']
EXECUTABLES = {'wmr_sim': ['sim_node'], 'wmr_planner': ['planner_node', 'plan'],
               'wmr_safety': ['safety_filter_node'], 'wmr_perception': ['obstacle_tracker'],
               'wmr_etc_controller': ['controller_node']}


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """Build a fresh colcon workspace holding copies of the four packages."""
    colcon = shutil.which('colcon', path=str(VENV / 'bin'))
    if colcon is None:
        pytest.fail('colcon is not installed in the venv (make setup installs it)')
    ws = tmp_path_factory.mktemp('colcon_ws')
    for name in PACKAGES:
        shutil.copytree(ROOT / name, ws / 'src' / name,
                        ignore=shutil.ignore_patterns('__pycache__', '*.egg-info', 'build'))
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV), CMAKE_PREFIX_PATH=str(VENV),
               PATH=f'{VENV / "bin"}:{os.environ.get("PATH", "/usr/bin:/bin")}')
    build = subprocess.run(
        [colcon, 'build', '--event-handlers', 'console_direct-',
         '--cmake-args', f'-DPython3_EXECUTABLE={sys.executable}', '-DBUILD_TESTING=OFF'],
        cwd=ws, env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, f'colcon build failed:\n{build.stdout}\n{build.stderr}'
    return ws, env


def _in_workspace(ws, env, command):
    """Run a shell command after sourcing the workspace's install/setup.sh."""
    script = f'. "{ws}/install/setup.sh" && {command}'
    return subprocess.run(['sh', '-c', script], cwd=ws, env=env, capture_output=True,
                          text=True, timeout=120)


def test_colcon_installs_ament_layout(workspace):
    ws, _ = workspace
    install = ws / 'install'
    for package, names in EXECUTABLES.items():
        assert (install / package / 'share' / package / 'package.xml').is_file()
        index = install / package / 'share' / 'ament_index' / 'resource_index' / 'packages'
        assert (index / package).is_file(), package
        for name in names:
            exe = install / package / 'lib' / package / name
            assert exe.is_file() and os.access(exe, os.X_OK), exe
    assert (install / 'wmr_interfaces' / 'share' / 'wmr_interfaces' / 'msg'
            / 'Trajectory.msg').is_file()


def test_sourced_workspace_imports_its_own_build(workspace):
    ws, env = workspace
    result = _in_workspace(ws, env, f'"{sys.executable}" -c "import wmr_interfaces.msg, '
                                    'wmr_planner; print(wmr_interfaces.__file__); '
                                    'print(wmr_planner.__file__)"')
    assert result.returncode == 0, result.stderr
    paths = result.stdout.split()
    assert all(str(ws / 'install') in p for p in paths), paths


def test_installed_executable_runs_with_ros_args(workspace):
    """The executable ros2 run would start: a bad parameter stops it with a clear error."""
    ws, env = workspace
    exe = ws / 'install' / 'wmr_sim' / 'lib' / 'wmr_sim' / 'sim_node'
    result = _in_workspace(ws, env, f'"{exe}" --ros-args -p physics_rate:=-1.0')
    assert result.returncode != 0
    assert 'physics_rate' in result.stderr + result.stdout
