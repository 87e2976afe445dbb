"""Linters are tests: flake8 and pep257 docstring style over every Python file of the project.

The settings are ament_lint's (ament_flake8: 99 columns; ament_pep257: its default ignore
list), so `colcon test` on an apt install and `make test` here agree.
"""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
SOURCES = ['wmr_common', 'wmr_bag', 'wmr_sim', 'wmr_planner', 'wmr_etc_controller', 'wmr_bringup',
           'bringup_scripts', 'test', 'tools',
           'conftest.py']
# ament_pep257: the pep257 convention plus its default ignore list.
PEP257_IGNORE = 'D100,D101,D102,D103,D104,D105,D106,D107,D203,D212,D404'


def _run(args):
    return subprocess.run(args, cwd=ROOT, capture_output=True, text=True)


def test_flake8():
    result = _run([sys.executable, '-m', 'flake8', '--config', str(ROOT / '.flake8'),
                   *SOURCES])
    assert result.returncode == 0, f'flake8 found problems:\n{result.stdout}{result.stderr}'


def test_pep257():
    result = _run([sys.executable, '-m', 'pydocstyle', '--convention=pep257',
                   f'--add-ignore={PEP257_IGNORE}',
                   '--match=(?!setup).*\\.py', *SOURCES])
    assert result.returncode == 0, f'pydocstyle found problems:\n{result.stdout}{result.stderr}'
