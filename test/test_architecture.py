"""The layering of docs/architecture.md, checked on the imports of every module (ast).

Arrows only point down: bringup_scripts -> wmr_bringup -> {wmr_planner, wmr_etc_controller ->
wmr_safety, wmr_sim} -> wmr_bag -> wmr_common -> wmr_interfaces (wmr_safety needs only the
bottom two). The planner, the controller and the filter never import the simulator, and nothing
imports wmr_bringup. Every project package a module imports is declared in its package.xml, and
so is every ROS package (messages, rclpy) and rosdep Python library it imports, so that an apt
install with rosdep gets them. No module outside test/ is longer than 1,000 lines (pylint's
max-module-lines).
"""

import ast
import pathlib
import xml.etree.ElementTree as ET

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROJECT = {'wmr_interfaces', 'wmr_common', 'wmr_bag', 'wmr_sim', 'wmr_planner', 'wmr_safety',
           'wmr_perception', 'wmr_etc_controller', 'wmr_bringup'}
BOTTOM = {'wmr_interfaces', 'wmr_common'}
#: What each ament_python package may import of the project (besides itself).
ALLOWED = {
    'wmr_common': {'wmr_interfaces'},
    'wmr_bag': {'wmr_common', 'wmr_interfaces'},
    'wmr_sim': BOTTOM | {'wmr_bag'},
    'wmr_planner': BOTTOM | {'wmr_bag'},
    'wmr_safety': BOTTOM,
    'wmr_perception': BOTTOM,
    'wmr_etc_controller': BOTTOM | {'wmr_bag', 'wmr_safety'},
    'wmr_bringup': PROJECT,
}
#: pylint's max-module-lines: a module is split where its ideas split, not at a count.
MAX_LINES = 1000


#: rosdep keys of the third-party Python libraries a package module may import.
PYTHON_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
               'mcap': 'python3-mcap-pip', 'rosbags': 'python3-rosbags-pip',
               'matplotlib': 'python3-matplotlib', 'threadpoolctl': 'python3-threadpoolctl'}
#: ROS packages imported under their own name besides the *_msgs / *_srvs ones.
ROS_PACKAGES = {'rclpy', 'ament_index_python', 'rosidl_runtime_py', 'rpyutils'}


def top_imports(path):
    """Return the top-level names of every absolute import in ``path`` (anywhere in it)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {alias.name.split('.')[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split('.')[0])
    return found


def external_keys(names):
    """Map imported top-level names to the package.xml keys that must declare them."""
    keys = {n for n in names if n in ROS_PACKAGES or n.endswith(('_msgs', '_srvs'))}
    return keys | {PYTHON_KEYS[n] for n in names if n in PYTHON_KEYS}


def project_imports(path):
    """Return the project packages ``path`` imports (anywhere in it, not only at the top)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found |= {name.split('.')[0] for name in names} & PROJECT
    return found


def modules(package, tests=False):
    folder = ROOT / package / ('test' if tests else package)
    return sorted(p for p in folder.rglob('*.py') if '__pycache__' not in p.parts)


def declared(package):
    root = ET.parse(ROOT / package / 'package.xml').getroot()
    tags = ('depend', 'exec_depend', 'build_export_depend')
    return {e.text.strip() for e in root if e.tag in tags and e.text}


def _violations(package, tests):
    allowed = ALLOWED[package] | {package}
    return [f'{p.relative_to(ROOT)} imports {sorted(project_imports(p) - allowed)}'
            for p in modules(package, tests) if project_imports(p) - allowed]


@pytest.mark.parametrize('package', sorted(ALLOWED))
def test_package_modules_import_only_lower_layers(package):
    assert modules(package), f'{package} has no modules (renamed?)'
    bad = _violations(package, tests=False)
    assert not bad, 'layering of docs/architecture.md broken by:\n' + '\n'.join(bad)


@pytest.mark.parametrize('package', sorted(ALLOWED))
def test_imported_packages_are_declared(package):
    used = set().union(*(project_imports(p) for p in modules(package))) - {package}
    missing = used - declared(package)
    assert not missing, f'{package} imports {sorted(missing)} without an exec_depend on it'


@pytest.mark.parametrize('package', sorted(ALLOWED))
def test_imported_ros_packages_and_libraries_are_declared(package):
    """A message package or library a module imports has an exec_depend (rosdep installs it)."""
    used = external_keys(set().union(*(top_imports(p) for p in modules(package))))
    missing = used - declared(package)
    assert not missing, f'{package} imports {sorted(missing)} without an exec_depend on it'


def test_the_external_checker_sees_message_packages(tmp_path):
    """An independent case: a nested sensor_msgs import and numpy map to their keys."""
    module = tmp_path / 'm.py'
    module.write_text('import numpy as np\n\ndef f():\n    from sensor_msgs.msg import LaserScan\n'
                      '    import os.path\n')
    assert external_keys(top_imports(module)) == {'sensor_msgs', 'python3-numpy'}


@pytest.mark.parametrize('package', sorted(ALLOWED))
def test_declared_dependencies_point_down(package):
    """package.xml names no project package above its own (wmr_sim for the planner, ...)."""
    upward = (declared(package) & PROJECT) - ALLOWED[package] - {package}
    assert not upward, f'{package}/package.xml depends on {sorted(upward)}'


@pytest.mark.parametrize('package', sorted(ALLOWED))
def test_package_tests_import_only_lower_layers(package):
    bad = _violations(package, tests=True)
    assert not bad, 'tests reach above their package:\n' + '\n'.join(bad)


def test_the_checker_sees_imports(tmp_path):
    """An independent case: a nested import of the simulator is found."""
    module = tmp_path / 'm.py'
    module.write_text('import os\n\ndef f():\n    from wmr_sim.simulator import Simulator\n'
                      '    import wmr_common.unicycle as u\n')
    assert project_imports(module) == {'wmr_sim', 'wmr_common'}


def _long_modules():
    skip = {'.venv', 'build', 'install', 'log', 'runs', '.git', 'test', '__pycache__'}
    found = []
    for path in sorted(ROOT.rglob('*.py')):
        parts = set(path.relative_to(ROOT).parts)
        if parts & skip:
            continue
        lines = len(path.read_text().splitlines())
        if lines > MAX_LINES:
            found.append(f'{path.relative_to(ROOT)}: {lines} lines')
    return found


def test_no_module_outside_test_exceeds_1000_lines():
    long = _long_modules()
    assert not long, f'modules over {MAX_LINES} lines:\n' + '\n'.join(long)
