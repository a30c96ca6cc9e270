"""Where the suite caches what it computes: CAPSUBOT_CACHE_DIR, else XDG_CACHE_HOME/capsubot, else
~/.cache/capsubot; numba's kernels in NUMBA_CACHE_DIR when set, else numba/ in that directory."""
import os
import pathlib
import sys
import types

from capsubot_common import cache


def test_the_cache_directory_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv('CAPSUBOT_CACHE_DIR', raising=False)
    monkeypatch.delenv('XDG_CACHE_HOME', raising=False)
    monkeypatch.delenv('NUMBA_CACHE_DIR', raising=False)
    monkeypatch.setenv('HOME', str(tmp_path / 'home'))
    assert cache.cache_dir() == tmp_path / 'home' / '.cache' / 'capsubot'
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    assert cache.cache_dir() == tmp_path / 'xdg' / 'capsubot'
    monkeypatch.setenv('CAPSUBOT_CACHE_DIR', str(tmp_path / 'mine'))
    assert cache.cache_dir() == tmp_path / 'mine'
    assert cache.numba_cache_dir() == tmp_path / 'mine' / 'numba'
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path / 'kernels'))
    assert cache.numba_cache_dir() == tmp_path / 'kernels'


def test_numba_is_pointed_at_the_cache_before_and_after_its_import(monkeypatch, tmp_path):
    monkeypatch.setenv('CAPSUBOT_CACHE_DIR', str(tmp_path))
    monkeypatch.delenv('NUMBA_CACHE_DIR', raising=False)
    config = types.SimpleNamespace(CACHE_DIR='')
    monkeypatch.setitem(sys.modules, 'numba.core.config', config)
    assert cache.configure_numba_cache() == tmp_path / 'numba'
    assert pathlib.Path(config.CACHE_DIR) == tmp_path / 'numba', 'numba imported already: its config is set'
    assert os.environ['NUMBA_CACHE_DIR'] == str(tmp_path / 'numba'), 'read by a numba imported later'
