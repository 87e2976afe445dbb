"""Aggregates of a sweep's results.csv, and the figure of them (``sweep.png``, issue 15 item 3).

Per varied key, the runs are grouped by its value: a ``--grid`` key by each grid value, a
``--vary`` key into :data:`BINS` equal bins over [lo, hi]. A group's aggregates are the number
of runs that gave figures, the share of them with at least one collision, the mean number of
collisions and the mean update reduction (``1 - events / ticks`` of summary.json). Runs with an
error are left out (counted in ``failed``). The figure has one panel per varied key with the
collision share and the mean update reduction of each group, exactly the values written to
``aggregates.csv``; with no varied key, one panel of all runs.
"""

from __future__ import annotations

import csv
import math
import pathlib
from typing import Any, Sequence

#: Bins of a --vary key.
BINS = 10
AGGREGATE_COLUMNS = ('key', 'option', 'group', 'lo', 'hi', 'x', 'runs', 'failed',
                     'collision_share', 'mean_collisions', 'mean_update_reduction')


def _float(text: str) -> float | None:
    if text in ('', 'None', None):
        return None
    try:
        return float(text)
    except ValueError:
        return None


def read_results(path: str | pathlib.Path) -> list[dict[str, str]]:
    """Return the rows of a results.csv as dicts of text."""
    with open(path, newline='') as stream:
        return list(csv.DictReader(stream))


def _group_stats(rows: Sequence[dict[str, str]]) -> dict[str, Any]:
    good = [r for r in rows if not r.get('error') and _float(r.get('collisions', '')) is not None]
    collisions = [_float(r['collisions']) or 0.0 for r in good]
    reductions = [v for v in (_float(r.get('update_reduction', '')) for r in good)
                  if v is not None]
    return {'runs': len(good), 'failed': len(rows) - len(good),
            'collision_share': (sum(1 for c in collisions if c > 0) / len(good)) if good
            else math.nan,
            'mean_collisions': (sum(collisions) / len(good)) if good else math.nan,
            'mean_update_reduction': (sum(reductions) / len(reductions)) if reductions
            else math.nan}


def aggregate(rows: Sequence[dict[str, str]], varied: Sequence[dict[str, Any]]
              ) -> list[dict[str, Any]]:
    """Return the aggregates per varied key and group (see the module docstring).

    ``varied``: one mapping per key, ``{'key', 'option' ('grid'|'vary'), 'lo', 'hi'}`` (and
    ``'values'`` for a grid).
    """
    out: list[dict[str, Any]] = []
    if not varied:
        out.append({'key': '(all runs)', 'option': '', 'group': 0, 'lo': math.nan,
                    'hi': math.nan, 'x': 0.0, **_group_stats(rows)})
        return out
    for spec in varied:
        key = spec['key']
        values = [(_float(r.get(key, '')), r) for r in rows]
        if spec['option'] == 'grid':
            for group, x in enumerate(spec['values']):
                members = [r for v, r in values if v is not None
                           and math.isclose(v, float(x), rel_tol=1e-9, abs_tol=1e-12)]
                out.append({'key': key, 'option': 'grid', 'group': group, 'lo': float(x),
                            'hi': float(x), 'x': float(x), **_group_stats(members)})
            continue
        lo, hi = float(spec['lo']), float(spec['hi'])
        width = (hi - lo) / BINS
        for group in range(BINS):
            a, b = lo + group * width, lo + (group + 1) * width
            last = group == BINS - 1
            members = [r for v, r in values if v is not None
                       and a <= v and (v < b or (last and v <= b))]
            if not members:
                continue
            out.append({'key': key, 'option': 'vary', 'group': group, 'lo': a, 'hi': b,
                        'x': 0.5 * (a + b), **_group_stats(members)})
    return out


def write_aggregates(path: str | pathlib.Path, aggregates: Sequence[dict[str, Any]]) -> None:
    """Write the aggregates as CSV (full precision)."""
    with open(path, 'w', newline='') as stream:
        writer = csv.DictWriter(stream, AGGREGATE_COLUMNS)
        writer.writeheader()
        for row in aggregates:
            writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})


def plot_sweep(path: str | pathlib.Path, aggregates: Sequence[dict[str, Any]],
               title: str = '') -> None:
    """Draw one panel per key: collision share (bars, left) and mean update reduction (right)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    keys = list(dict.fromkeys(a['key'] for a in aggregates))
    fig, axes = plt.subplots(len(keys), 1, figsize=(7.0, 2.8 * len(keys) + 0.6),
                             squeeze=False)
    for ax, key in zip(axes[:, 0], keys):
        groups = [a for a in aggregates if a['key'] == key]
        xs = [a['x'] for a in groups]
        widths = [0.8 * (a['hi'] - a['lo']) if a['hi'] > a['lo'] else None for a in groups]
        if any(w is None for w in widths):
            spread = (max(xs) - min(xs)) if len(xs) > 1 else 1.0
            step = spread / max(len(xs) - 1, 1)
            widths = [0.6 * step] * len(xs)
        share = [100.0 * a['collision_share'] for a in groups]
        ax.bar(xs, share, width=widths, color='tab:red', alpha=0.45,
               label='runs with a collision [%]')
        ax.set_ylabel('runs with a collision [%]', color='tab:red')
        ax.set_ylim(0.0, max(5.0, max((s for s in share if s == s), default=0.0) * 1.15))
        twin = ax.twinx()
        reduction = [100.0 * a['mean_update_reduction'] for a in groups]
        twin.plot(xs, reduction, 'o-', color='tab:blue', label='mean update reduction [%]')
        twin.set_ylabel('mean update reduction [%]', color='tab:blue')
        runs = sum(a['runs'] for a in groups)
        ax.set_xlabel(f'{key} ({runs} runs)' if key != '(all runs)' else f'all runs ({runs})')
        ax.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
