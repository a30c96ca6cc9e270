"""Start the suite's executables as separate processes for tests.

`NodeProcess` runs an installed executable (install/<pkg>/lib/<pkg>/<exe>, the
place `ros2 run` looks) with ROS arguments, logs its output to a file, and
stops it with SIGINT (then SIGTERM, SIGKILL) so shutdown paths are exercised.
"""
from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import time
from collections.abc import Iterable, Mapping

ROOT = pathlib.Path(__file__).resolve().parents[2]
INSTALL = ROOT / 'install'


def executable(package: str, name: str) -> pathlib.Path:
    """Path of an installed node executable; fails clearly if not built."""
    path = INSTALL / package / 'lib' / package / name
    if not path.exists():
        raise FileNotFoundError(f'{path} missing: run `make setup` first')
    return path


def ros_args(parameters: Mapping[str, object] | None = None,
             params_file: str | os.PathLike | None = None,
             node_name: str | None = None, namespace: str | None = None) -> list[str]:
    """`--ros-args` list for parameters (name -> value), a YAML file, a node name and a
    namespace."""
    args: list[str] = ['--ros-args']
    if node_name:
        args += ['-r', f'__node:={node_name}']
    if namespace and namespace != '/':
        args += ['-r', f'__ns:={namespace}']
    if params_file:
        args += ['--params-file', str(params_file)]
    for key, value in (parameters or {}).items():
        if isinstance(value, bool):
            text = 'true' if value else 'false'
        elif isinstance(value, (list, tuple)):
            text = '[' + ','.join(repr(v) if isinstance(v, str) else str(v) for v in value) + ']'
        else:
            text = str(value)
        args += ['-p', f'{key}:={text}']
    return args


class NodeProcess:
    """A node (or any command) in its own process, output logged to a file."""

    def __init__(self, command: Iterable[str], log_path: os.PathLike,
                 env: Mapping[str, str] | None = None):
        self.command = [str(c) for c in command]
        self.log_path = pathlib.Path(log_path)
        self.env = dict(os.environ)
        self.env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.env['PYTHONUNBUFFERED'] = '1'
        self.env.update(env or {})
        self.process: subprocess.Popen | None = None
        self._log = None

    @classmethod
    def node(cls, package: str, name: str, log_dir: os.PathLike, *,
             parameters: Mapping[str, object] | None = None,
             params_file: str | os.PathLike | None = None,
             extra_args: Iterable[str] = (), env: Mapping[str, str] | None = None,
             log_name: str | None = None, namespace: str | None = None) -> NodeProcess:
        """A node executable with `--ros-args` parameters (in `namespace`, if given)."""
        command = [str(executable(package, name)), *extra_args,
                   *ros_args(parameters, params_file, namespace=namespace)]
        log = pathlib.Path(log_dir) / f'{log_name or name}.log'
        return cls(command, log, env)

    def start(self) -> NodeProcess:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, 'wb')
        self.process = subprocess.Popen(self.command, stdout=self._log,
                                        stderr=subprocess.STDOUT, env=self.env,
                                        start_new_session=True)
        return self

    def __enter__(self) -> NodeProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def returncode(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def output(self) -> str:
        """Everything the process printed so far."""
        if self._log:
            self._log.flush()
        return self.log_path.read_text(errors='replace') if self.log_path.exists() else ''

    def send_signal(self, sig: int) -> None:
        if self.process and self.process.poll() is None:
            self.process.send_signal(sig)

    def wait(self, timeout: float) -> int:
        assert self.process is not None
        return self.process.wait(timeout=timeout)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int | None:
        """Stop with `sig`, escalating to SIGTERM then SIGKILL; return the exit code."""
        if self.process is None:
            return None
        for signal_to_send, wait_s in ((sig, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if self.process.poll() is not None:
                break
            self.process.send_signal(signal_to_send)
            try:
                self.process.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
        if self._log:
            self._log.close()
            self._log = None
        return self.process.returncode


def wait_for(predicate, timeout: float, interval: float = 0.02, what: str = 'condition'):
    """Poll `predicate()` until truthy; return its value or raise TimeoutError."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise TimeoutError(f'timed out after {timeout:.1f} s waiting for {what}')


def describe_process(pid: int) -> str:
    """State and kernel wait channel of a process and each of its threads (for a failure
    message: which call a process that should have ended is blocked in)."""
    try:
        threads = sorted(os.listdir(f'/proc/{pid}/task'), key=int)
    except FileNotFoundError:
        return f'{pid}: gone'
    lines = []
    for tid in threads:
        base = f'/proc/{pid}/task/{tid}'
        try:
            with open(f'{base}/stat') as stat:
                fields = stat.read().rsplit(') ', 1)
            name = fields[0].split(' (', 1)[1]
            with open(f'{base}/wchan') as wchan:
                channel = wchan.read().strip() or '-'
        except (FileNotFoundError, IndexError):
            continue
        lines.append(f'  {tid} {name}: state {fields[1][:1]}, waiting in {channel}')
    return f'{pid}:\n' + '\n'.join(lines)


def alive(pid: int) -> bool:
    """True while the process runs (a zombie left to a non-reaping init counts as gone)."""
    try:
        with open(f'/proc/{pid}/stat') as stat:
            return not stat.read().rsplit(') ', 1)[1].startswith('Z')
    except FileNotFoundError:
        return False
