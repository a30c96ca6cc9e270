"""`capsubot up` killed or hung up on: no node survives it and the output ends off.

SIGHUP is what a closed terminal or ssh session sends (tested with a real pseudo-terminal
whose master is closed, so writing to it fails too); SIGKILL cannot be caught, so the
nodes must die with `capsubot up` by themselves (parent-death signal) and turn the
output off on their way out.
"""
import os
import pathlib
import pty
import re
import select
import signal
import subprocess
import threading
import time

import pytest
from rclpy.qos import qos_profile_sensor_data

from capsubot_msgs.msg import CapsuleState, PwmCommand
from support.bags.reading import read_bag
from support.instruments.supply_emulator import SupplyEmulator
from support.processes import NodeProcess, alive, describe_process, wait_for
from support.ros.driver_session import Session

pytestmark = pytest.mark.e2e

GONE_WITHIN = 5.0  # s: the acceptance criterion
COMMAND = PwmCommand(period=0.06, duty=0.7, amplitude=12.0)


def node_pids(output: str) -> dict[str, int]:
    return {name: int(pid) for name, pid in re.findall(r'\[up\] (\w+) is up \(pid (\d+)\)', output)}


class Feeder(Session):
    """The PWM command at 20 Hz, as from a controller, and what the driver publishes."""

    def __init__(self):
        super().__init__('signal_test_client')
        self.client.collect(CapsuleState, '/capsubot/state', qos_profile_sensor_data)
        self.feed(COMMAND.period, COMMAND.duty, COMMAND.amplitude)

    def wait_output_on(self, emulator=None) -> None:
        """The output on and, with the simulator, simulated (its kernels loaded: a node busy
        loading them would answer a signal only afterwards)."""
        if emulator is not None:
            self.wait_driving(lambda: emulator.state()['live'], 'the output on')
            return
        self.wait_driving(lambda: any(m.force for m in self.client.messages('/capsubot/state')),
                          'the simulator pulling')
        # The state may reach this client before the latched schedule that caused it does.
        self.wait_driving(lambda: bool(self.schedules()) and self.schedules()[-1].output_enabled,
                          'the output on')


def wait_ready(output, process, what='capsubot up ready'):
    wait_for(lambda: 'suite ready' in output() or process.poll() is not None, 120, what=what)
    assert process.poll() is None, output()[-3000:]
    return node_pids(output())


def ros_log_env(tmp_path) -> dict[str, str]:
    """The nodes' ROS log files under tmp_path: what they logged after `capsubot up`, whose
    pipe carried their output, died."""
    return {'ROS_LOG_DIR': str(tmp_path / 'ros_log')}


def check_gone(pids: dict[str, int], since: float, log_dir=None) -> float:
    try:
        wait_for(lambda: not any(alive(pid) for pid in pids.values()), GONE_WITHIN + 5,
                 what=f'nodes {pids} to end')
    except TimeoutError as error:
        report = [str(error)] + [f'{name} {describe_process(pid)}'
                                 for name, pid in pids.items() if alive(pid)]
        for log in sorted(pathlib.Path(log_dir).glob('*.log')) if log_dir else ():
            report.append(f'--- {log.name}:\n' + log.read_text(errors='replace')[-1500:])
        raise AssertionError('\n'.join(report)) from None
    elapsed = time.monotonic() - since
    assert elapsed <= GONE_WITHIN, f'nodes took {elapsed:.1f} s to end'
    return elapsed


def test_sighup_from_a_closed_terminal_stops_the_suite_in_order(tmp_path):
    bag = tmp_path / 'bag'
    master, slave = pty.openpty()
    up = subprocess.Popen(['capsubot', 'up', '--record', str(bag)], stdin=slave, stdout=slave,
                          stderr=slave, start_new_session=True, env={
                              **os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'},
                          preexec_fn=lambda: __import__('fcntl').ioctl(
                              0, __import__('termios').TIOCSCTTY, 0))
    os.close(slave)
    chunks: list[bytes] = []
    hang_up = threading.Event()

    def terminal():
        """Collect the output; on hang_up close the master here (a read blocked in another
        thread would keep it open, and no SIGHUP would come)."""
        while not hang_up.is_set():
            ready, _, _ = select.select([master], [], [], 0.05)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:
                    break
                if not data:
                    break
                chunks.append(data)
        os.close(master)
    reader = threading.Thread(target=terminal, daemon=True)
    reader.start()

    def output() -> str:
        return b''.join(chunks).decode(errors='replace')
    feeder = None
    try:
        pids = wait_ready(output, up)
        feeder = Feeder()
        feeder.wait_output_on()
        since = time.monotonic()
        hang_up.set()  # the terminal goes away: SIGHUP, and every write to it fails
        reader.join(timeout=5)
        assert up.wait(timeout=30) == 0
        print(f'SIGHUP: nodes ended {check_gone(pids, since):.2f} s after the hang-up')
        # The driver exited once this reader acknowledged its last schedule; the client's
        # executor may still be taking it.
        wait_for(lambda: not feeder.schedules()[-1].output_enabled, 5, what='the output off')
    finally:
        hang_up.set()
        if feeder:
            feeder.close()
        if up.poll() is None:
            up.kill()
    messages = read_bag(bag)  # whole: metadata.yaml and a summary, readable by rosbags
    assert not messages['/capsubot/supply_state'][-1][1].output_enabled
    assert not messages['/capsubot/schedule'][-1][1].output_enabled


@pytest.mark.parametrize('backend', ['sim', 'scpi'])
def test_sigkill_to_capsubot_up_leaves_no_node_and_the_output_off(tmp_path, backend):
    emulator = SupplyEmulator(tmp_path).start() if backend == 'scpi' else None
    args = ['capsubot', 'up'] + (['--backend', 'scpi', '--resource', emulator.resource]
                                 if emulator else [])
    up = NodeProcess(args, tmp_path / 'up.log', env=ros_log_env(tmp_path)).start()
    feeder = None
    try:
        pids = wait_ready(up.output, up.process)
        feeder = Feeder()
        feeder.wait_output_on(emulator)
        since = time.monotonic()
        up.send_signal(signal.SIGKILL)
        gone = check_gone(pids, since, ros_log_env(tmp_path)['ROS_LOG_DIR'])
        print(f'SIGKILL ({backend}): nodes ended {gone:.2f} s after it')
        try:
            off = wait_for(lambda: [s for s in feeder.schedules() if s.reason == 'shutdown'], 5,
                           what='the shutdown schedule')
        except TimeoutError as error:
            raise AssertionError(feeder.schedules()[-3:]) from error
        assert not off[-1].output_enabled and not feeder.schedules()[-1].output_enabled, \
            feeder.schedules()[-3:]
        if emulator:
            state = emulator.state()
            # the driver, not the watchdog
            assert not state['live'] and state['protection'] == '', state['log'][-10:]
            assert 'OUTP OFF,(@1)' in state['log'][-6:], state['log'][-10:]
    finally:
        if feeder:
            feeder.close()
        up.stop()
        if emulator:
            emulator.stop()


def test_sighup_to_capsubot_up_with_a_supply_verifies_the_output_off_on_it(tmp_path):
    with SupplyEmulator(tmp_path) as emulator:
        up = NodeProcess(['capsubot', 'up', '--backend', 'scpi', '--resource', emulator.resource],
                         tmp_path / 'up.log').start()
        feeder = None
        try:
            pids = wait_ready(up.output, up.process)
            feeder = Feeder()
            feeder.wait_output_on(emulator)
            since = time.monotonic()
            up.send_signal(signal.SIGHUP)
            assert up.wait(timeout=30) == 0
            check_gone(pids, since)
        finally:
            if feeder:
                feeder.close()
            up.stop()
        text = up.output()
        assert f'verified: {emulator.resource} reports its output off (OUTP? 0)' in text, text[-2000:]
        assert 'verified: driver_node reports the output off' in text
        assert not emulator.state()['live']


def test_a_dead_driver_with_a_supply_is_turned_off_directly(tmp_path):
    with SupplyEmulator(tmp_path) as emulator:
        up = NodeProcess(['capsubot', 'up', '--backend', 'scpi', '--resource', emulator.resource],
                         tmp_path / 'up.log').start()
        feeder = None
        try:
            pids = wait_ready(up.output, up.process)
            feeder = Feeder()
            feeder.wait_output_on(emulator)
            os.kill(pids['driver_node'], signal.SIGKILL)
            assert up.wait(timeout=30) == 1
        finally:
            if feeder:
                feeder.close()
            up.stop()
        text = up.output()
        assert 'node driver_node died (exit code -9)' in text
        assert 'turning the supply output off directly' in text
        assert re.search(r'verified: sent output off to TCPIP::\S+: confirmed \(OUTP\? 0\)', text), \
            text[-2000:]
        assert not emulator.state()['live']
