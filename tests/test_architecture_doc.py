"""docs/ARCHITECTURE.md's module map names every module of every package, and nothing else.

Pure and fast: compares the module paths the page names in inline code
(`capsubot_x/.../name.py`) with the Python files under src/*/<package>/ (and the launch
files), `__init__.py` and the packages' test/ folders aside. tests/test_docs.py checks
that what a page names exists; this checks that the map leaves nothing out.
"""
from __future__ import annotations

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAGE = ROOT / 'docs' / 'ARCHITECTURE.md'
MODULE_PATH = re.compile(r'`(capsubot_[a-z]+/[\w/.]*\.py)`')


def package_modules() -> set[str]:
    """Every module of the workspace's packages as `package/path/module.py`."""
    found = set()
    for package in sorted(path.parent for path in (ROOT / 'src').glob('*/package.xml')):
        for path in package.rglob('*.py'):
            relative = path.relative_to(package)
            if relative.parts[0] in ('test', 'setup.py') or path.name == '__init__.py':
                continue
            inner = relative.relative_to(package.name) if relative.parts[0] == package.name else relative
            found.add(f'{package.name}/{inner.as_posix()}')
    return found


def test_the_module_map_lists_every_module():
    named = set(MODULE_PATH.findall(PAGE.read_text(encoding='utf-8')))
    missing = sorted(package_modules() - named)
    assert not missing, f'docs/ARCHITECTURE.md does not name {missing}: add them to the module map'


def test_the_module_map_names_no_module_that_is_not_there():
    named = set(MODULE_PATH.findall(PAGE.read_text(encoding='utf-8')))
    stale = sorted(named - package_modules())
    assert not stale, f'docs/ARCHITECTURE.md names {stale}, which are not in src/'
