"""The documentation stays true to the repository: size, links, paths, commands, generated pages.

Pure and fast: reads the Markdown files, the benchmark results and the `capsubot`
argument parser; starts nothing.
"""
from __future__ import annotations

import contextlib
import importlib.util
import io
import pathlib
import re
import shlex

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = ROOT / 'README.md'
README_MAX_CHARACTERS = 8000
DOCS = ROOT / 'docs'
PACKAGES = sorted(path.parent for path in (ROOT / 'src').glob('*/package.xml'))
PAGES = sorted([README, *DOCS.glob('*.md'), *(ROOT / 'src').glob('*/README.md')])
# Generated from the code's parameter and topic tables by their own tool, which is tested
# beside it; only their links are checked here.
GENERATED_ELSEWHERE = {DOCS / 'parameters.md', DOCS / 'topics.md'}
WRITTEN_PAGES = [page for page in PAGES if page not in GENERATED_ELSEWHERE]

FENCE = re.compile(r'^(```|~~~)(.*?)$(.*?)^\1\s*$', re.MULTILINE | re.DOTALL)
INLINE_CODE = re.compile(r'`([^`\n]+)`')
LINK = re.compile(r'!?\[[^\]]*\]\(([^)\s]+)(?:\s+"[^"]*")?\)')
HEADING = re.compile(r'^#{1,6}\s+(.+?)\s*#*\s*$', re.MULTILINE)
HTML_ANCHOR = re.compile(r'<a\s+(?:id|name)="([^"]+)"', re.IGNORECASE)
EXTERNAL = ('http://', 'https://', 'mailto:')
# A repository path in inline code: a top-level folder or a package's module folder first.
REPOSITORY_PATH = re.compile(r'^(?:src|tests|bench|scripts|docs|capsubot_[a-z]+)/[\w./-]*$')
INTERFACE = re.compile(r'^capsubot_msgs/(msg|srv)/(\w+)$')
MODULE_FILE = re.compile(r'^\w+\.py$')
PACKAGE_FOLDER = re.compile(r'^\w+/$')
# A duration or a speed-up, as a timing pasted into the README would state it.
MEASURED_FIGURE = re.compile(r'\b\d+(?:[.,]\d+)?\s*(?:s|min|minutes|seconds|hours|h|x faster)\b')


def prose(text: str) -> str:
    """The text without its fenced code blocks (links and headings there are not Markdown)."""
    return FENCE.sub('', text)


def code_blocks(text: str, languages: tuple[str, ...]) -> list[str]:
    return [match.group(3) for match in FENCE.finditer(text)
            if match.group(2).strip() in languages]


def slug(heading: str) -> str:
    """The anchor GitHub gives a heading: its text lower-cased, punctuation dropped, spaces as -."""
    text = re.sub(r'[`*_]{2,}|[`*]', '', heading)  # formatting marks, not the text's underscores
    text = re.sub(r'\[([^\]]*)\]\([^)]*\)', r'\1', text)  # a link's text
    return re.sub(r'[^\w\- ]', '', text.strip().lower()).replace(' ', '-')


def anchors(page: pathlib.Path) -> set[str]:
    text = prose(page.read_text(encoding='utf-8'))
    found: set[str] = set(HTML_ANCHOR.findall(text))
    counts: dict[str, int] = {}
    for heading in HEADING.findall(text):
        base = slug(heading)
        count = counts.get(base, 0)
        counts[base] = count + 1
        found.add(base if count == 0 else f'{base}-{count}')
    return found


def relative(path: pathlib.Path) -> str:
    return str(path.relative_to(ROOT))


def test_the_readme_is_a_front_page():
    size = len(README.read_text(encoding='utf-8'))
    assert size <= README_MAX_CHARACTERS, (
        f'README.md has {size} characters, more than {README_MAX_CHARACTERS}: '
        'move details to docs/')


def test_the_readme_pastes_no_measured_figures():
    """Durations and speed-ups belong to docs/performance.md, generated from bench/results."""
    figures = MEASURED_FIGURE.findall(prose(README.read_text(encoding='utf-8')))
    assert not figures, f'README.md states measured figures {figures}: link docs/performance.md'


@pytest.mark.parametrize('page', PAGES, ids=relative)
def test_every_relative_link_and_anchor_resolves(page):
    broken = []
    for target in LINK.findall(INLINE_CODE.sub('', prose(page.read_text(encoding='utf-8')))):
        if target.startswith(EXTERNAL):
            continue
        path_part, _, anchor = target.partition('#')
        destination = (page.parent / path_part).resolve() if path_part else page
        if not destination.exists():
            broken.append(f'{target}: no file {destination}')
        elif anchor and destination.suffix == '.md' and anchor not in anchors(destination):
            broken.append(f'{target}: no heading with the anchor #{anchor} '
                          f'in {relative(destination)}')
    assert not broken, f'{relative(page)}: ' + '; '.join(broken)


def test_the_readme_links_every_docs_page_and_package_readme():
    text = README.read_text(encoding='utf-8')
    linked = {(README.parent / target.partition('#')[0]).resolve()
              for target in LINK.findall(prose(text)) if not target.startswith(EXTERNAL)}
    wanted = [*DOCS.glob('*.md'), *(package / 'README.md' for package in PACKAGES)]
    missing = [relative(page) for page in wanted if page.resolve() not in linked]
    assert not missing, f'README.md does not link: {missing}'


@pytest.mark.parametrize('package', PACKAGES, ids=lambda path: path.name)
def test_every_package_has_a_readme(package):
    assert (package / 'README.md').is_file(), f'{relative(package)} has no README.md'


def _repository_files() -> dict[str, list[pathlib.Path]]:
    """Every Python file of the workspace, by file name."""
    files: dict[str, list[pathlib.Path]] = {}
    for folder in ('src', 'tests', 'bench', 'scripts'):
        for path in (ROOT / folder).rglob('*.py'):
            files.setdefault(path.name, []).append(path)
    return files


def _path_problem(path: str, page: pathlib.Path, python_files: dict) -> str:
    """Why a path named in a page does not exist, '' when it does (or is not a path)."""
    interface = INTERFACE.match(path)
    if interface:
        kind, name = interface.groups()
        exists = (ROOT / 'src' / 'capsubot_msgs' / kind / f'{name}.{kind}').is_file()
        return '' if exists else f'{path}: no such interface in src/capsubot_msgs'
    package = page.parent if page.parent.parent == ROOT / 'src' else None
    if REPOSITORY_PATH.match(path):
        bases = [ROOT, ROOT / 'src', *(ROOT / 'src' / folder.name for folder in PACKAGES)]
        if package is not None:
            bases.append(package / package.name)
        found = any((base / path).exists() for base in bases)
        return '' if found else f'{path}: no such file or folder'
    if MODULE_FILE.match(path):
        if package is not None:
            found = any((package / package.name).rglob(path))
            return '' if found else f'{path}: no such module in {relative(package)}'
        return '' if path in python_files else f'{path}: no such Python file in the workspace'
    if package is not None and PACKAGE_FOLDER.match(path):
        found = (package / path).is_dir() or (package / package.name / path).is_dir()
        return '' if found else f'{path}: no such folder in {relative(package)}'
    return ''


@pytest.mark.parametrize('page', WRITTEN_PAGES, ids=relative)
def test_every_file_a_page_names_exists(page):
    python_files = _repository_files()
    problems = [problem for path in INLINE_CODE.findall(prose(page.read_text(encoding='utf-8')))
                if (problem := _path_problem(path, page, python_files))]
    assert not problems, f'{relative(page)} names what is not there: ' + '; '.join(problems)


def _command_lines(page: pathlib.Path) -> list[str]:
    """The `capsubot ...` command lines of a page's bash blocks, continuations joined,
    comments dropped."""
    lines = []
    for block in code_blocks(page.read_text(encoding='utf-8'), ('bash', 'sh')):
        for line in block.replace('\\\n', ' ').splitlines():
            if line.strip().startswith('capsubot '):
                lines.append(shlex.join(shlex.split(line, comments=True)))
    return lines


@pytest.mark.parametrize('page', WRITTEN_PAGES, ids=relative)
def test_every_documented_command_line_parses(page):
    from capsubot_bringup.cli import build_parser
    refused = []
    for line in _command_lines(page):
        errors = io.StringIO()
        try:
            with contextlib.redirect_stderr(errors):
                build_parser().parse_args(shlex.split(line)[1:])
        except SystemExit:
            refused.append(f'{line!r}: {errors.getvalue().strip().splitlines()[-1]}')
    assert not refused, f'{relative(page)}: ' + '; '.join(refused)


def _performance_generator():
    path = ROOT / 'scripts' / 'generate_performance_docs.py'
    spec = importlib.util.spec_from_file_location('generate_performance_docs', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_performance_page_is_what_the_benchmark_results_give():
    generator = _performance_generator()
    expected = generator.render(generator.load_results())
    committed = generator.OUTPUT.read_text(encoding='utf-8')
    assert committed == expected, (
        'docs/performance.md differs from bench/results/*.json: run '
        'python scripts/generate_performance_docs.py and commit the result')


def test_the_performance_page_refuses_results_without_a_section():
    generator = _performance_generator()
    results = generator.load_results()
    results['a_new_benchmark'] = {'benchmark': 'a_new_benchmark'}
    with pytest.raises(generator.ResultsError, match='a_new_benchmark'):
        generator.render(results)


def test_the_performance_page_says_which_field_a_result_lacks():
    generator = _performance_generator()
    results = generator.load_results()
    del results['map']['runs']
    with pytest.raises(generator.ResultsError, match="map.json has no 'runs'"):
        generator.render(results)


def test_the_slug_is_the_one_github_gives():
    assert slug("The supply's own protection") == 'the-supplys-own-protection'
    assert slug('`capsubot up`') == 'capsubot-up'
    assert slug('Choosing (T, tau)') == 'choosing-t-tau'
    assert slug('### `capsubot_common`'.lstrip('# ')) == 'capsubot_common'
    assert slug('Start-up') == 'start-up'
