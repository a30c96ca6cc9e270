"""Rows of numbers as markdown and CSV, the paper's Table 3, and values JSON can hold."""
from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence

import numpy as np

from .sweeps import Eq15Fit


def _format(value) -> str:
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    if isinstance(value, float):
        if math.isnan(value):
            return ''
        # Times since the epoch (real-time recordings) keep their milliseconds.
        return f'{value:.3f}' if abs(value) >= 1e4 else f'{value:.6g}'
    return str(value)


def markdown_table(rows: Sequence[dict]) -> str:
    """A markdown table of rows (dicts with the same keys)."""
    if not rows:
        return '(no rows)\n'
    keys = list(rows[0])
    lines = ['| ' + ' | '.join(keys) + ' |', '|' + '|'.join('---' for _ in keys) + '|']
    lines += ['| ' + ' | '.join(_format(row[k]) for k in keys) + ' |' for row in rows]
    return '\n'.join(lines) + '\n'


def csv_text(rows: Sequence[dict]) -> str:
    buffer = io.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return buffer.getvalue()


def table3(fits: Sequence[tuple[float, Eq15Fit]]) -> str:
    """Eq. (15) fits laid out as the paper's Table 3 (markdown): per period T (s), the
    values, standard errors and 95 % intervals of tau_c, omega_s and A (m/s)."""
    lines = ['|  | T (s) | tau_c | omega_s | A (m/s) |', '|---|---|---|---|---|']
    for period, fit in fits:
        lines.append(f'| Value | {period:.6g} | {fit.tau_c:.5f} | {fit.omega_s:.5f} | {fit.amplitude:.5g} |')
        lines.append(f'| Std. error | Fixed | {fit.stderr["tau_c"]:.5f} | {fit.stderr["omega_s"]:.5f} | '
                     f'{fit.stderr["A"]:.3g} |')
        ci = fit.ci95
        lines.append(f'| 95 % CI | Fixed | [{ci["tau_c"][0]:.5f}, {ci["tau_c"][1]:.5f}] | '
                     f'[{ci["omega_s"][0]:.5f}, {ci["omega_s"][1]:.5f}] | '
                     f'[{ci["A"][0]:.4g}, {ci["A"][1]:.4g}] |')
    return '\n'.join(lines) + '\n'


def json_safe(value):
    """`value` with numpy scalars and arrays as Python numbers and lists, NaN and infinities as None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.floating, np.integer)):
        return json_safe(value.item())
    return value
