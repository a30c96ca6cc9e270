"""The real ROS 2 command-line tools (ros2, launch, launch_ros, launch_testing) for tests, installed once
per virtual environment.

PyPI has no wheels of them; the shared archive's `install.sh VENV PREFIX` (in
`../shared/ros2cli/` next to the repository, as in CI) builds them into the
venv in about 2 minutes. `ros2_environment()` installs them on first use
(stamped with the script's and archive's hashes, under a file lock, so the
suite installs once per venv), or uses a system ROS 2 Jazzy where `ros2` is
on PATH, and returns the environment to run `ros2` with; it skips the
calling test, saying why, when neither is there. The product never needs them.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess

import pytest

from support.processes import ROOT

SHARED = ROOT.parent / 'shared' / 'ros2cli'
VENV = ROOT / '.venv'
PREFIX = VENV / 'ros2cli'
STAMP = VENV / '.capsubot-stamps' / 'ros2cli'
_environment: dict[str, str] | None = None


def _source_key() -> str:
    digest = hashlib.sha256()
    for name in ('install.sh', 'COMMITS', 'ros2-jazzy-cli-src.tar.gz'):
        path = SHARED / name
        if path.exists():
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _install() -> None:
    STAMP.parent.mkdir(parents=True, exist_ok=True)
    with open(STAMP.with_suffix('.lock'), 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if installed():
            return
        key = _source_key()
        # The script's own pip installs (osrf-pycommon, importlib-metadata, ...) take the
        # workspace's pins, as everything else in the venv does.
        result = subprocess.run(['bash', str(SHARED / 'install.sh'), str(VENV), str(PREFIX)],
                                capture_output=True, text=True, timeout=900,
                                env={**os.environ, 'PIP_CONSTRAINT': str(ROOT / 'constraints.txt')})
        if result.returncode != 0:
            raise RuntimeError(f'{SHARED / "install.sh"} failed:\n{result.stdout}\n{result.stderr}')
        STAMP.write_text(key)


def installed() -> bool:
    """True when the tools are installed in the venv for the current sources."""
    return STAMP.exists() and STAMP.read_text() == _source_key() and (PREFIX / 'setup.bash').exists()


def install_in_background() -> subprocess.Popen | None:
    """Start installing the tools in a process of their own (None when nothing to do).

    The suite's first tests (the packages' unit tests, one process) leave a core
    free: the install overlaps them instead of adding its minutes to the first
    test that needs `ros2`, which waits on the same lock.
    """
    if not ((SHARED / 'install.sh').exists() and VENV.exists()) or installed():
        return None
    return subprocess.Popen([str(VENV / 'bin' / 'python'), '-m', 'support.ros.ros2cli'], cwd=ROOT / 'tests',
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def ros2_environment() -> dict[str, str]:
    """The environment in which `ros2 ...` runs (installing the tools first if needed)."""
    global _environment
    if _environment is not None:
        return _environment
    base = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    if (SHARED / 'install.sh').exists() and VENV.exists():
        _install()
        script = f'source {ROOT / "env.sh"} && source {PREFIX / "setup.bash"} && env -0'
    elif shutil.which('ros2') and os.environ.get('ROS_DISTRO') == 'jazzy':
        script = f'source {ROOT / "env.sh"} && env -0'
    else:
        pytest.skip(f'no ROS 2 command-line tools: neither {SHARED / "install.sh"} nor a system '
                    'ROS 2 Jazzy (ros2 on PATH) is available')
    output = subprocess.run(['bash', '-c', script], capture_output=True, env=base, check=True,
                            timeout=60).stdout
    _environment = dict(item.split('=', 1) for item in output.decode().split('\0') if '=' in item)
    _environment['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return _environment


def ros2(*args: str, timeout: float = 60.0, **kwargs) -> subprocess.CompletedProcess:
    """Run `ros2 ARGS...` to completion in the tools' environment."""
    return subprocess.run(['ros2', *args], env=ros2_environment(), capture_output=True, text=True,
                          timeout=timeout, **kwargs)


if __name__ == '__main__':  # the background install of install_in_background()
    _install()
