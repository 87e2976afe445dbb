"""pep257 docstring style over this package (ament_pep257 when importable, else pydocstyle).

Without ament_pep257, pydocstyle runs with ament_pep257's defaults: the pep257 convention
minus its default ignore list.
"""

import pathlib
import subprocess
import sys

import pytest

try:
    from ament_pep257.main import main_with_errors
except ImportError:  # not on PyPI: the same check through the tool itself
    main_with_errors = None

PACKAGE = pathlib.Path(__file__).resolve().parents[1]
# ament_pep257's default ignore list.
PEP257_IGNORE = 'D100,D101,D102,D103,D104,D105,D106,D107,D203,D212,D404'


@pytest.mark.pep257
@pytest.mark.linter
def test_pep257():
    if main_with_errors is None:
        result = subprocess.run([sys.executable, '-m', 'pydocstyle', '--convention=pep257',
                                 f'--add-ignore={PEP257_IGNORE}', '--match=(?!setup).*\\.py',
                                 str(PACKAGE)], capture_output=True, text=True)
        assert result.returncode == 0, \
            f'pydocstyle found problems:\n{result.stdout}{result.stderr}'
    else:
        rc, errors = main_with_errors(argv=[str(PACKAGE)])
        assert rc == 0, f'pep257 found {len(errors)} problems:\n' + '\n'.join(map(str, errors))
