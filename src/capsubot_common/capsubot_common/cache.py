"""Where the suite keeps what it computes once: compiled model kernels and velocity maps.

One directory for every way the project is installed (colcon symlink or copy
install, a read-only install prefix on a real ROS machine): $CAPSUBOT_CACHE_DIR,
else $XDG_CACHE_HOME/capsubot, else ~/.cache/capsubot. Numba's compiled
kernels go to $NUMBA_CACHE_DIR when the user set it, else to `numba/` in that
directory, never next to the installed sources (which may not be writable).
No numba or rclpy import here.
"""
from __future__ import annotations

import os
import pathlib
import sys
from typing import Any


def cache_dir() -> pathlib.Path:
    """The project's cache directory (not created here)."""
    if os.environ.get('CAPSUBOT_CACHE_DIR'):
        return pathlib.Path(os.environ['CAPSUBOT_CACHE_DIR'])
    base = os.environ.get('XDG_CACHE_HOME') or pathlib.Path.home() / '.cache'
    return pathlib.Path(base) / 'capsubot'


def numba_cache_dir() -> pathlib.Path:
    """Where numba's compiled kernels are cached: $NUMBA_CACHE_DIR, else <cache_dir>/numba."""
    if os.environ.get('NUMBA_CACHE_DIR'):
        return pathlib.Path(os.environ['NUMBA_CACHE_DIR'])
    return cache_dir() / 'numba'


def configure_numba_cache() -> pathlib.Path:
    """Point numba's kernel cache at `numba_cache_dir()`; call before any @njit(cache=True).

    Numba reads NUMBA_CACHE_DIR when it is first imported; if it was imported
    already, its config is set directly (it is read again for every function
    decorated afterwards).
    """
    path = numba_cache_dir()
    os.environ.setdefault('NUMBA_CACHE_DIR', str(path))
    config: Any = sys.modules.get('numba.core.config')  # a module: its attributes are numba's settings
    if config is not None:
        config.CACHE_DIR = str(path)
    return path
