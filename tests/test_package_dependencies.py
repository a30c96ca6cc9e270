"""Every import of a package's Python code is declared in its package.xml, and no package imports one
above it in the layers of the workspace.

The imports are read with ast from each ament_python package under src/ (its module, launch files
and scripts: exec_depend or depend; its test/ folder: also test_depend), lazy imports inside
functions included. A module is mapped to the rosdep key package.xml names: the workspace's and
ROS's packages by their own name (the ament index says which are ROS packages; launch and
launch_ros, which this workspace installs only for its tests, count once declared), the Python
libraries by THIRD_PARTY below; the standard library needs nothing. A module found nowhere fails
the test, so a new dependency is declared on purpose.
"""
from __future__ import annotations

import ast
import os
import pathlib
import sys
import xml.etree.ElementTree as ElementTree

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SOURCES = ROOT / 'src'

THIRD_PARTY = {
    'cv2': 'python3-opencv',
    'hypothesis': 'python3-hypothesis',
    'lz4': 'python3-lz4',
    'matplotlib': 'python3-matplotlib',
    'mcap': 'python3-mcap',
    'mcap_ros2': 'python3-mcap-ros2-support',
    'numba': 'python3-numba',
    'numpy': 'python3-numpy',
    'psutil': 'python3-psutil',
    'pytest': 'python3-pytest',
    'pyvisa': 'python3-pyvisa',
    'pyvisa_py': 'python3-pyvisa-py',
    'rosbags': 'python3-rosbags',
    'scipy': 'python3-scipy',
    'serial': 'python3-serial',
    'tqdm': 'python3-tqdm',
    'usb': 'python3-usb',
    'yaml': 'python3-yaml',
    'zstandard': 'python3-zstandard',
}
"""Python libraries: import name -> rosdep key."""

LAYERS = {
    'capsubot_msgs': 0,
    'capsubot_common': 1,
    'capsubot_sim': 2,
    'capsubot_driver': 3, 'capsubot_controller': 3,
    'capsubot_bag': 4,
    # The tracker writes bags (capsubot track) and meets the controller's velocity estimate.
    'capsubot_calibration': 5, 'capsubot_tracker': 5,
    'capsubot_bringup': 6,
}
"""The workspace's layers: a package imports only packages of lower layers (the interfaces lowest)."""

TEST_HELPERS = {'support', 'controller_maps', 'reference_comparisons', 'fixed_step', 'scpi_fakes', 'lab_sweeps'}
"""Modules of the tests themselves (pytest.ini's pythonpath), not dependencies."""

RUNTIME_TAGS = ('depend', 'exec_depend')
TEST_TAGS = RUNTIME_TAGS + ('test_depend',)


def python_packages() -> list[pathlib.Path]:
    """The ament_python packages under src/."""
    found = []
    for manifest in sorted(SOURCES.glob('*/package.xml')):
        build_type = ElementTree.parse(manifest).getroot().findtext('export/build_type')
        if build_type == 'ament_python':
            found.append(manifest.parent)
    return found


def declared(package: pathlib.Path, tags: tuple[str, ...]) -> set[str]:
    root = ElementTree.parse(package / 'package.xml').getroot()
    return {element.text.strip() for tag in tags for element in root.findall(tag)}


def imported_modules(files, base: pathlib.Path) -> dict[str, set[str]]:
    """Top-level module -> the files (relative to base) that import it; relative imports left out."""
    modules: dict[str, set[str]] = {}
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                modules.setdefault(name.split('.')[0], set()).add(str(path.relative_to(base)))
    return modules


def ros_packages() -> set[str]:
    """The packages of the ament index (the ROS packages this environment has)."""
    found = set()
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        index = pathlib.Path(prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages'
        if index.is_dir():
            found.update(entry.name for entry in index.iterdir())
    return found


def dependency_key(module: str, ros: set[str]) -> str | None:
    """The rosdep key of an imported module; None for the standard library."""
    if module in sys.stdlib_module_names or module == '__future__':
        return None
    if module in THIRD_PARTY:
        return THIRD_PARTY[module]
    if module in LAYERS or module in ros:
        return module
    raise LookupError(module)


def sources(package: pathlib.Path) -> tuple[list[pathlib.Path], list[pathlib.Path]]:
    """(the package's product files, its test files); setup.py is the build's, not the package's."""
    product, tests = [], []
    for path in sorted(package.rglob('*.py')):
        if path.name == 'setup.py' and path.parent == package:
            continue
        (tests if package / 'test' in path.parents else product).append(path)
    return product, tests


def undeclared_imports(package: pathlib.Path, ros: set[str]) -> list[str]:
    """What the package imports without declaring it, one line each."""
    product, tests = sources(package)
    problems = []
    for files, tags, tag in ((product, RUNTIME_TAGS, 'exec_depend'), (tests, TEST_TAGS, 'test_depend')):
        allowed = declared(package, tags)
        for module, where in sorted(imported_modules(files, package.parent).items()):
            if module == package.name or (files is tests and module in TEST_HELPERS):
                continue
            try:
                key = dependency_key(module, ros | allowed)  # a declared ROS package need not be installed
            except LookupError:
                problems.append(f'{module} (imported by {", ".join(sorted(where))}) is neither the '
                                'standard library, a ROS package nor in THIRD_PARTY of this test')
                continue
            if key is not None and key not in allowed:
                problems.append(f'<{tag}>{key}</{tag}> missing: {module} is imported by '
                                f'{", ".join(sorted(where))}')
    return problems


PACKAGES = python_packages()


def test_the_workspace_has_its_python_packages():
    assert {p.name for p in PACKAGES} == set(LAYERS) - {'capsubot_msgs'}


@pytest.mark.parametrize('package', PACKAGES, ids=lambda p: p.name)
def test_every_import_is_declared_in_package_xml(package):
    ros = ros_packages()
    assert 'rclpy' in ros, 'no ament index with rclpy: source env.sh (AMENT_PREFIX_PATH)'
    problems = undeclared_imports(package, ros)
    assert not problems, f'{package.name}/package.xml:\n' + '\n'.join(problems)


@pytest.mark.parametrize('package', PACKAGES, ids=lambda p: p.name)
def test_no_import_runs_up_the_layers(package):
    product, tests = sources(package)
    upward = {module: where for module, where in imported_modules(product + tests, SOURCES).items()
              if module in LAYERS and module != package.name and LAYERS[module] >= LAYERS[package.name]}
    assert not upward, (f'{package.name} (layer {LAYERS[package.name]}) imports '
                        + '; '.join(f'{module} (layer {LAYERS[module]}) in {", ".join(sorted(where))}'
                                    for module, where in sorted(upward.items())))


def test_the_check_finds_a_lazy_import_that_is_not_declared(tmp_path):
    package = tmp_path / 'capsubot_common'
    (package / 'capsubot_common').mkdir(parents=True)
    (package / 'test').mkdir()
    (package / 'package.xml').write_text('<package format="3"><name>capsubot_common</name>'
                                         '<exec_depend>rclpy</exec_depend></package>')
    (package / 'capsubot_common' / 'module.py').write_text(
        'import os\nimport rclpy\nfrom . import names\n\n\ndef f():\n    from numpy import linalg\n')
    (package / 'test' / 'test_module.py').write_text('import pytest\nfrom support import processes\n')
    assert undeclared_imports(package, {'rclpy'}) == [
        '<exec_depend>python3-numpy</exec_depend> missing: numpy is imported by '
        'capsubot_common/capsubot_common/module.py',
        '<test_depend>python3-pytest</test_depend> missing: pytest is imported by capsubot_common/test/test_module.py']
