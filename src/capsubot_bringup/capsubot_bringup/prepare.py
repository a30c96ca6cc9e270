"""`capsubot prepare`: compile the model kernels and build the default velocity map, once.

`make setup` runs it, so no node compiles or computes anything heavy while
the suite comes up: the simulator and the controller load the compiled
kernels from numba's cache and the controller loads the default map from the
project's cache (capsubot_common.cache). A stamp in the numba cache directory
records what was prepared (model sources, numba and Python versions, map
file); when it matches and the files are there, the command returns in a
fraction of a second without importing numba.
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import json
import pathlib
import sys
import time

STAMP_NAME = 'capsubot-prepared.json'


def _model_key() -> str:
    """What the compiled kernels and the default map depend on, without importing them."""
    spec = importlib.util.find_spec('capsubot_sim.model')
    digest = hashlib.sha256()
    for source in sorted(pathlib.Path(spec.origin).parent.glob('*.py')):
        digest.update(source.name.encode())
        digest.update(source.read_bytes())
    digest.update(importlib.metadata.version('numba').encode())
    digest.update(sys.version.encode())
    return digest.hexdigest()


def _stamp_path() -> pathlib.Path:
    from capsubot_common.cache import numba_cache_dir
    return numba_cache_dir() / STAMP_NAME


def is_prepared() -> bool:
    """True when the kernels and the default map were prepared for the current sources."""
    try:
        stamp = json.loads(_stamp_path().read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return False
    return (stamp.get('key') == _model_key()
            and pathlib.Path(stamp.get('map', '')).is_file()
            and any(_stamp_path().parent.rglob('*.nbi')))


def run(out=sys.stdout, force: bool = False, progress_bar: bool | None = None) -> int:
    """Compile (or load) the kernels and build (or load) the default map; the exit code."""
    from capsubot_common.cache import cache_dir, configure_numba_cache

    def say(text: str) -> None:
        out.write(f'[prepare] {text}\n')
        out.flush()

    if not force and is_prepared():
        say(f'model kernels and default velocity map ready (cache {cache_dir()})')
        return 0
    numba_dir = configure_numba_cache()
    say(f'compiling the model kernels into {numba_dir} (first time: about 20-60 s)')
    from capsubot_sim.warm_up import warm_up
    say(f'model kernels ready ({warm_up():.1f} s)')

    from tqdm import tqdm

    from capsubot_controller import velocity_map as vm
    grid = vm.MapGrid()
    started = time.perf_counter()
    with tqdm(total=grid.size, unit='point', desc='[prepare] default velocity map', file=out,
              disable=not (out.isatty() if progress_bar is None else progress_bar),
              mininterval=0.5) as bar:
        velocity_map, path = vm.load_or_build_cached(
            grid=grid, jobs=_cpu_count(), log=say, progress=lambda done: bar.update(done - bar.n))
    say(f'default velocity map ready: {path} ({len(velocity_map)} points, '
        f'{time.perf_counter() - started:.1f} s)')
    stamp = _stamp_path()
    stamp.parent.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps({'key': _model_key(), 'map': str(path)}), encoding='utf-8')
    return 0


def _cpu_count() -> int:
    import os
    return len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else (os.cpu_count() or 1)
