"""`capsubot supply idn` against the emulator and `capsubot pwm` into a sim-backend driver."""
import subprocess

from support.instruments.supply_emulator import SupplyEmulator
from support.processes import INSTALL, NodeProcess, wait_for

CAPSUBOT = str(INSTALL / 'capsubot_bringup' / 'lib' / 'capsubot_bringup' / 'capsubot')


def run(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([CAPSUBOT, *args], capture_output=True, text=True, timeout=timeout)


def test_supply_idn_prints_identity_and_the_error_queue(tmp_path):
    with SupplyEmulator(tmp_path) as emulator:
        emulator.write('NOT:A:COMMAND')
        result = run('supply', 'idn', '--resource', emulator.resource)
        assert result.returncode == 0, result.stderr
        lines = result.stdout.splitlines()
        assert lines[0].startswith('*IDN?') and 'N6700C' in lines[0]
        assert lines[1].startswith('SYST:ERR? -113,"Undefined header')
        assert emulator.state()['queued_errors'] == 0
        assert emulator.state()['setting_commands'] == 0  # nothing was changed


def test_supply_idn_fails_cleanly_when_nothing_listens(tmp_path):
    emulator = SupplyEmulator(tmp_path).start()
    resource = emulator.resource
    emulator.kill()
    result = run('supply', 'idn', '--resource', resource, '--timeout', '0.5')
    assert result.returncode == 1 and 'refused' in result.stderr


def test_pwm_rejects_bad_arguments_before_publishing():
    result = run('pwm', '--period', '0.06', '--duty', '1.5', '--amplitude', '12')
    assert result.returncode == 2 and '--duty must be in (0, 1)' in result.stderr


def test_pwm_command_reaches_the_driver_and_a_rejection_is_reported(tmp_path):
    driver = NodeProcess.node('capsubot_driver', 'driver_node', tmp_path,
                              parameters={'autostart': True, 'backend': 'sim'}).start()
    try:
        result = run('pwm', '--period', '0.06', '--duty', '0.7', '--amplitude', '12',
                     '--wait', '20')
        assert result.returncode == 0, result.stderr
        assert result.stdout.startswith('accepted by driver_node: period=0.06 s')
        wait_for(lambda: 'schedule 3: output off (watchdog)' in driver.output(), 20,
                 what='the command to run and time out')
        assert 'command rejected' not in driver.output()
        # One command alone ends in the watchdog, which latches the output off.
        result = run('pwm', '--period', '0.06', '--duty', '0.7', '--amplitude', '12')
        assert result.returncode == 1
        assert 'rejected the command: driver_node is inactive: output latched off' in result.stderr
        assert 're-arm it with `capsubot driver activate`' in result.stderr
        result = run('pwm', '--period', '0.06', '--duty', '0.7', '--amplitude', '99')
        assert result.returncode == 1 and 'rejected' in result.stderr
        # Re-armed without ros2cli: commands are accepted again.
        result = run('driver', 'activate')
        assert result.returncode == 0 and result.stdout.startswith('/driver_node active'), result.stderr
        assert run('driver', 'activate').stdout.startswith('/driver_node is already active')
        result = run('pwm', '--period', '0.06', '--duty', '0.7', '--amplitude', '12')
        assert result.returncode == 0, result.stderr
    finally:
        driver.stop()


def test_pwm_beyond_a_limit_is_reported_with_the_driver_reason(tmp_path):
    # In a namespace: `capsubot pwm --namespace` reaches that robot's driver only.
    driver = NodeProcess.node('capsubot_driver', 'driver_node', tmp_path, namespace='/rail2',
                              parameters={'autostart': True, 'backend': 'sim'}).start()
    try:
        result = run('pwm', '--namespace', '/rail2', '--period', '0.06', '--duty', '0.7',
                     '--amplitude', '25', '--duration', '0.5', '--wait', '20')
        assert result.returncode == 1
        assert 'rejected the command: amplitude 25 V above max_voltage 20 V' in result.stderr
        assert 'accepted' not in result.stdout
        result = run('pwm', '--period', '0.06', '--duty', '0.7', '--amplitude', '5', '--wait', '1')
        assert result.returncode == 1 and 'no subscriber on /capsubot/pwm' in result.stderr
    finally:
        driver.stop()
