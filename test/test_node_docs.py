"""docs/nodes.md's parameter tables are the nodes' own tables (tools/node_docs.py)."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_every_node_parameter_is_documented_with_its_default():
    out = subprocess.run([sys.executable, str(ROOT / 'tools' / 'node_docs.py')],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_the_check_fails_on_a_stale_table(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / 'tools'))
    try:
        import node_docs
    finally:
        sys.path.pop(0)
    page = tmp_path / 'nodes.md'
    page.write_text(node_docs.PAGE.read_text().replace('| `physics_rate` | `200.0`',
                                                       '| `physics_rate` | `100.0`'))
    monkeypatch.setattr(node_docs, 'PAGE', page)
    assert node_docs.main([]) == 1
    assert node_docs.main(['--write']) == 0 and node_docs.main([]) == 0
