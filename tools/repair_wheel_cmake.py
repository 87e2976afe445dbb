#!/usr/bin/env python3
"""Repair the CMake exports of ROS 2 wheels installed in a virtual environment.

The ROS 2 wheels on PyPI export CMake targets whose INTERFACE_INCLUDE_DIRECTORIES name the
Python and numpy include directories of the machine that built them (a manylinux prefix such
as ``/opt/python/cp311-cp311``). CMake refuses imported targets with non-existent include
paths, so building an interface package against the wheels fails. This script rewrites those
paths, inside the given prefix only, to the include directories of the running interpreter.

It is idempotent and touches nothing outside ``PREFIX/share``. On an apt install of ROS 2 it is
not needed and not run.

Usage: python tools/repair_wheel_cmake.py PREFIX
"""

from __future__ import annotations

import pathlib
import re
import sys
import sysconfig

# /opt/python/cp311-cp311/include/python3.11 and .../site-packages/numpy/_core/include
_BUILD_PREFIX = r'/opt/python/cp3\d+-cp3\d+m?'
_PYTHON_INCLUDE = re.compile(_BUILD_PREFIX + r'/include/python3\.\d+m?')
_NUMPY_INCLUDE = re.compile(
    _BUILD_PREFIX + r'/lib/python3\.\d+/site-packages/numpy/(?:_core|core)/include')


def repair(prefix: pathlib.Path) -> list[pathlib.Path]:
    """Rewrite foreign include paths in ``prefix/share/**/*.cmake``; return the files changed."""
    import numpy  # imported here: only the venv that holds the wheels needs it

    python_include = sysconfig.get_paths()['include']
    numpy_include = numpy.get_include()
    changed = []
    for path in sorted((prefix / 'share').glob('*/cmake/*.cmake')):
        text = path.read_text()
        if '/opt/python/' not in text:
            continue
        new = _NUMPY_INCLUDE.sub(numpy_include, text)
        new = _PYTHON_INCLUDE.sub(python_include, new)
        if new != text:
            path.write_text(new)
            changed.append(path)
    return changed


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    prefix = pathlib.Path(argv[1]).resolve()
    if not (prefix / 'share').is_dir():
        print(f'repair_wheel_cmake: {prefix}/share does not exist', file=sys.stderr)
        return 1
    changed = repair(prefix)
    print(f'repair_wheel_cmake: rewrote build-machine include paths in {len(changed)} files'
          f' under {prefix}/share')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
