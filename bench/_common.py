"""Shared helpers of the benchmarks: timing, a plain-text table and the JSON result file.

Each benchmark writes bench/results/<name>.json (written to a .tmp file first
and renamed, so a reader never sees half a file) and prints a short table.
"""
from __future__ import annotations

import json
import os
import pathlib
import platform
import time
from collections.abc import Callable, Sequence
from typing import Any

RESULTS_DIR = pathlib.Path(__file__).resolve().parent / 'results'


def time_call(function: Callable[[], Any], *, repeat: int = 1) -> tuple[float, Any]:
    """Best wall time (s) of `repeat` calls of function() and the last result."""
    best = float('inf')
    result = None
    for _ in range(max(1, repeat)):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    return {'python': platform.python_version(), 'machine': platform.machine(),
            'cpus': os.cpu_count(), 'load_average_1min': os.getloadavg()[0]}


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A plain-text table with right-aligned columns; floats in 4 significant digits."""
    def cell(value: Any) -> str:
        if isinstance(value, float):
            return f'{value:.4g}'
        return str(value)

    text_rows = [[cell(value) for value in row] for row in rows]
    widths = [max(len(str(h)), *(len(r[i]) for r in text_rows)) if text_rows else len(str(h))
              for i, h in enumerate(headers)]
    lines = ['  '.join(str(h).rjust(w) for h, w in zip(headers, widths, strict=True)),
             '  '.join('-' * w for w in widths)]
    lines += ['  '.join(value.rjust(w) for value, w in zip(row, widths, strict=True)) for row in text_rows]
    return '\n'.join(lines)


def write_results(name: str, data: dict[str, Any]) -> pathlib.Path:
    """Write data (plus the machine description) to bench/results/<name>.json; return the path."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f'{name}.json'
    temporary = path.with_suffix('.json.tmp')
    payload = {'benchmark': name, 'machine': machine(), **data}
    temporary.write_text(json.dumps(payload, indent=2, sort_keys=False) + '\n')
    temporary.replace(path)
    return path
