"""mypy on this package's ROS-free core modules (ament_mypy when importable, else mypy).

The settings are the repository's ``mypy.ini`` (found in a parent directory): rclpy and the
message packages have no stubs, so their missing imports are ignored. The nodes (rclpy glue)
are not checked; ``CORE_MODULES`` names what is.
"""

import pathlib
import subprocess
import sys
import tempfile

import pytest

try:
    from ament_mypy.main import main as ament_mypy_main
except ImportError:  # not on PyPI: the same check through the tool itself
    ament_mypy_main = None

PACKAGE = pathlib.Path(__file__).resolve().parents[1]
#: The ROS-free core modules checked, relative to the package directory.
CORE_MODULES = ['wmr_etc_controller/barrier.py', 'wmr_etc_controller/baselines.py',
                'wmr_etc_controller/config.py', 'wmr_etc_controller/controller.py',
                'wmr_etc_controller/critic.py', 'wmr_etc_controller/estimation.py',
                'wmr_etc_controller/learning.py', 'wmr_etc_controller/learning_safeguards.py',
                'wmr_etc_controller/linear_game.py',
                'wmr_etc_controller/policy.py', 'wmr_etc_controller/records.py',
                'wmr_etc_controller/shield.py',
                'wmr_etc_controller/tracking.py']


def _config(name):
    for parent in PACKAGE.parents:
        if (parent / name).is_file():
            return parent / name
    pytest.fail(f'{name} not found above {PACKAGE} (it sits at the repository root)')


@pytest.mark.mypy
@pytest.mark.linter
def test_mypy():
    config = str(_config('mypy.ini'))
    paths = [PACKAGE / m for m in CORE_MODULES]
    missing = [str(p) for p in paths if not p.is_file()]
    assert not missing, f'CORE_MODULES of {__file__} names modules that are gone: {missing}'
    cache = pathlib.Path(tempfile.gettempdir()) / 'wmr_mypy_cache' / PACKAGE.name
    files = [str(p) for p in paths]
    if ament_mypy_main is None:
        result = subprocess.run([sys.executable, '-m', 'mypy', '--config-file', config,
                                 '--cache-dir', str(cache), *files],
                                capture_output=True, text=True)
        assert result.returncode == 0, f'mypy found problems:\n{result.stdout}{result.stderr}'
    else:
        rc = ament_mypy_main(argv=['--config', config, '--cache-dir', str(cache), *files])
        assert rc == 0, 'mypy found type errors (see the output above)'
