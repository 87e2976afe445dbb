"""Linters are tests: flake8 (with the import order) and pep257 over what no package holds.

The packages lint themselves, the ament way: ``<package>/test/test_flake8.py``,
``test_pep257.py`` and ``test_mypy.py``, which ``colcon test`` runs as well. This file covers
the rest of the tree (command lines, cross-package tests, tools) with the same settings:
the repository's ``.flake8`` (ament_flake8's, google import order) and ament_pep257's
default ignore list.
"""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
SOURCES = ['bringup_scripts', 'test', 'tools', 'conftest.py']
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


def test_every_python_file_is_linted_somewhere():
    """Each top-level folder with Python files is a package (linting itself) or in SOURCES."""
    skip = {'.venv', 'build', 'install', 'log', 'runs', '.git', '.hypothesis'}
    unlinted = []
    for folder in sorted(p for p in ROOT.iterdir() if p.is_dir() and p.name not in skip):
        if (folder / 'package.xml').is_file() or folder.name in SOURCES:
            continue
        if any('__pycache__' not in f.parts for f in folder.rglob('*.py')):
            unlinted.append(folder.name)
    assert not unlinted, f'Python files outside every lint test: {unlinted} (add to SOURCES)'


def test_no_citation_of_files_outside_the_repository():
    """Docs and code cite docs/paper_readings.md, not the session notes a clone does not have."""
    bad = []
    for path in sorted(ROOT.rglob('*')):
        parts = path.relative_to(ROOT).parts
        if (path.suffix not in ('.py', '.md') or parts[0] in ('.venv', 'build', 'install', 'log')
                or path.name == 'CHANGES.md' or '__pycache__' in parts
                or path == pathlib.Path(__file__).resolve()):
            continue
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            if 'PAPER_NOTES' in line or 'shared/seed' in line or '../shared/' in line:
                bad.append(f'{path.relative_to(ROOT)}:{number}: {line.strip()}')
    assert not bad, 'cites files outside the repository:\n' + '\n'.join(bad)
