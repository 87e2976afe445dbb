"""Run the planner with single-threaded OpenBLAS (without adding a dependency).

Measured on the project's 2-core machines: the planner's matrices are small (n = 2N <= a few
hundred), and multi-threaded OpenBLAS made a full plan about 4x slower and much noisier than
one thread. ``OPENBLAS_NUM_THREADS=1`` only works before numpy is imported, which the CLI,
the node and the benchmark do; a library caller may have imported numpy long before. So
:func:`single_threaded_blas` does what ``threadpoolctl`` does for OpenBLAS: it finds the
OpenBLAS libraries loaded in the process (numpy's and scipy's wheels each bundle one, with
prefixed symbols) and sets their thread count for the duration, restoring it afterwards.
Where that is not possible (no /proc, another BLAS) it does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
from typing import Iterator

_NAMES = (('openblas_get_num_threads', 'openblas_set_num_threads'),
          ('openblas_get_num_threads64_', 'openblas_set_num_threads64_'),
          ('scipy_openblas_get_num_threads', 'scipy_openblas_set_num_threads'),
          ('scipy_openblas_get_num_threads64_', 'scipy_openblas_set_num_threads64_'))
_LOCK = threading.Lock()
_depth = 0
_saved: list[tuple[object, int]] = []
_found: list[tuple[object, object]] | None = None


def _openblas_controls() -> list[tuple[object, object]]:
    """Return (get, set) thread-count functions of the OpenBLAS libraries (looked up once)."""
    global _found
    if _found is None:
        _found = _find_openblas()
    return _found


def _find_openblas() -> list[tuple[object, object]]:
    try:
        with open('/proc/self/maps') as maps:
            paths = sorted({line.split()[-1] for line in maps
                            if 'openblas' in line.lower() and '.so' in line})
    except OSError:
        return []
    controls = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get_name, set_name in _NAMES:
            get, put = getattr(lib, get_name, None), getattr(lib, set_name, None)
            if get is not None and put is not None:
                get.restype = ctypes.c_int
                put.argtypes = [ctypes.c_int]
                controls.append((get, put))
                break
    return controls


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Limit the loaded OpenBLAS libraries to one thread inside the ``with`` block."""
    global _depth
    with _LOCK:
        if _depth == 0:
            _saved.clear()
            try:
                for get, put in _openblas_controls():
                    _saved.append((put, int(get())))
                    put(1)
            except (OSError, AttributeError, ValueError):
                pass
        _depth += 1
    try:
        yield
    finally:
        with _LOCK:
            _depth -= 1
            if _depth == 0:
                for put, count in _saved:
                    put(count)
                _saved.clear()
