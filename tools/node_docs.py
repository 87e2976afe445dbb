#!/usr/bin/env python3
"""Generate the parameter tables of docs/nodes.md from the nodes' own parameter tables.

    .venv/bin/python tools/node_docs.py            # exit 1 and name the tables that differ
    .venv/bin/python tools/node_docs.py --write    # rewrite them in docs/nodes.md

Each table sits between ``<!-- parameters: NODE -->`` and ``<!-- end parameters -->`` in
docs/nodes.md; the rest of the page is written by hand. ``test/test_node_docs.py`` runs the
check, so a parameter added, removed or changed without its documentation fails the tests.
"""

from __future__ import annotations

import importlib
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGE = ROOT / 'docs' / 'nodes.md'
#: node name -> (module, attribute) of its ParameterSpec table.
TABLES = {
    'sim_node': ('wmr_sim.settings', 'PARAMETERS'),
    'planner_node': ('wmr_planner.node_config', 'PARAMETERS'),
    'controller_node': ('wmr_etc_controller.node_parameters', 'PARAMETERS'),
    'safety_filter_node': ('wmr_safety.safety_filter_node', 'PARAMETERS'),
    'obstacle_tracker': ('wmr_perception.tracker_node', 'PARAMETERS'),
}
_BLOCK = re.compile(
    r'(<!-- parameters: (?P<node>[\w]+) -->\n)(?P<body>.*?)(<!-- end parameters -->)', re.S)


def _cell(text: str) -> str:
    return text.replace('|', '\\|').replace('\n', ' ')


def table(node: str) -> str:
    """Return the markdown table of ``node``'s parameters."""
    module, name = TABLES[node]
    specs = getattr(importlib.import_module(module), name)
    rows = ['| parameter | default | allowed | meaning |', '|---|---|---|---|']
    for spec in specs:
        allowed = spec.allowed_text() or '-'
        meaning = spec.description + (' (read-only)' if spec.read_only else '')
        rows.append(f'| `{spec.name}` | `{_cell(spec.default_text())}` | {_cell(allowed)} | '
                    f'{_cell(meaning)} |')
    return '\n'.join(rows) + '\n'


def render(page: str) -> tuple[str, list[str]]:
    """Return the page with every table regenerated, and the nodes whose table changed."""
    changed: list[str] = []

    def replace(match: re.Match[str]) -> str:
        node = match.group('node')
        if node not in TABLES:
            raise SystemExit(f'node_docs: {PAGE}: unknown node {node!r} in a parameters block')
        new = table(node)
        if new != match.group('body'):
            changed.append(node)
        return match.group(1) + new + match.group(4)

    return _BLOCK.sub(replace, page), changed


def main(argv: list[str]) -> int:
    """Check (default) or ``--write`` the tables; return the exit code."""
    page = PAGE.read_text()
    new, changed = render(page)
    missing = [n for n in TABLES if f'<!-- parameters: {n} -->' not in page]
    if '--write' in argv:
        PAGE.write_text(new)
        print(f'node_docs: rewrote {", ".join(changed) or "nothing"}')
        return 0
    if changed or missing:
        print(f'node_docs: out of date: {", ".join(changed) or "-"}; without a table: '
              f'{", ".join(missing) or "-"} (run tools/node_docs.py --write)', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
