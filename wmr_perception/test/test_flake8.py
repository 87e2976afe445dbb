"""flake8 over this package, the ament way (ament_flake8 when importable, else flake8).

The settings are the repository's ``.flake8`` (ament_flake8's, plus the google import order
with the project's packages as application imports), found in a parent directory.
"""

import pathlib
import subprocess
import sys

import pytest

try:
    from ament_flake8.main import main_with_errors
except ImportError:  # not on PyPI: the same check through the tool itself
    main_with_errors = None

PACKAGE = pathlib.Path(__file__).resolve().parents[1]


def _config(name):
    for parent in PACKAGE.parents:
        if (parent / name).is_file():
            return parent / name
    pytest.fail(f'{name} not found above {PACKAGE} (it sits at the repository root)')


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    config = str(_config('.flake8'))
    if main_with_errors is None:
        result = subprocess.run([sys.executable, '-m', 'flake8', '--config', config,
                                 str(PACKAGE)], capture_output=True, text=True)
        assert result.returncode == 0, f'flake8 found problems:\n{result.stdout}{result.stderr}'
    else:
        rc, errors = main_with_errors(argv=['--config', config, str(PACKAGE)])
        assert rc == 0, f'flake8 found {len(errors)} problems:\n' + '\n'.join(errors)
