"""Every capsubot message survives a round trip through another process over DDS."""
import math
import os
import sys
import time

import pytest
from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from capsubot_msgs.msg import CapsuleState, ControllerStatus, PwmCommand, SupplyState, Tracking, VoltageSchedule
from support.processes import ROOT, NodeProcess, wait_for


def header(seconds: int) -> Header:
    return Header(stamp=Time(sec=seconds, nanosec=123_456_789), frame_id='rail')


SAMPLES = {
    PwmCommand: PwmCommand(header=header(1), period=0.060, duty=0.70, amplitude=12.0),
    VoltageSchedule: VoltageSchedule(
        header=header(2), sequence=7, start_time=Time(sec=3, nanosec=5_000_000), step=0.001,
        voltages=[12.0] * 42 + [0.0] * 18, output_enabled=True, requested_period=0.0604,
        requested_duty=0.7, amplitude=12.0, period=0.060, duty=0.7, on_steps=42, reason='command'),
    SupplyState: SupplyState(
        header=header(3), backend='scpi', identity='Keysight Technologies,N6705C,MY1234,D.01.09',
        resource='TCPIP::127.0.0.1::5025::SOCKET', connected=True, output_enabled=True, running=True,
        state='active', voltage_setpoint=12.0, period=0.06, duty=0.7, schedule_sequence=7,
        measured_voltage=11.98, measured_current=math.nan, fault='', stop_reason='',
        last_rejection='amplitude 25 V above max_voltage 20 V'),
    CapsuleState: CapsuleState(header=header(4), x=0.0123, x_dot=-0.004, xi=0.0021, xi_dot=0.1,
                               force=1.25, friction=-0.76, voltage=12.0, stuck=True),
    Tracking: Tracking(header=header(5), housing=0.101, core=0.1035),
    ControllerStatus: ControllerStatus(
        header=header(6), commanded_velocity=0.02, target_velocity=0.021, predicted_velocity=0.0205,
        measured_velocity=math.nan, period=0.1, duty=0.3, amplitude=12.0, mode='closed_loop',
        policy='nearest', saturated=False, stopped=False, message='ok'),
}


def fields_equal(a, b) -> bool:
    """Field-by-field equality that treats NaN as equal to NaN."""
    for name in a.get_fields_and_field_types():
        va, vb = getattr(a, name), getattr(b, name)
        if hasattr(va, 'get_fields_and_field_types'):
            if not fields_equal(va, vb):
                return False
        elif isinstance(va, float) and math.isnan(va):
            if not (isinstance(vb, float) and math.isnan(vb)):
                return False
        elif list(va) != list(vb) if not isinstance(va, (str, bool, int, float)) else va != vb:
            return False
    return True


@pytest.fixture
def echo(tmp_path):
    types = [f'capsubot_msgs/msg/{cls.__name__}' for cls in SAMPLES]
    process = NodeProcess([sys.executable, '-m', 'support.ros.echo_node', *types],
                          tmp_path / 'echo.log',
                          env={'PYTHONPATH': f"{ROOT / 'tests'}:{os.environ.get('PYTHONPATH', '')}"})
    with process:
        wait_for(lambda: 'ready' in process.output(), 30, what='echo node')
        yield process


@pytest.mark.parametrize('cls', list(SAMPLES), ids=lambda c: c.__name__)
def test_message_round_trips_through_another_process(ros_client, echo, cls):
    name = cls.__name__
    ros_client.collect(cls, f'/echo/out/{name}', 50)
    publisher = ros_client.publisher(cls, f'/echo/in/{name}', 50)
    ros_client.wait_for_subscribers(publisher, timeout=20)
    sent = SAMPLES[cls]

    def arrived():
        publisher.publish(sent)
        time.sleep(0.05)
        return ros_client.messages(f'/echo/out/{name}')

    received = wait_for(arrived, 20, what=f'{name} back from the echo node')[0]
    assert fields_equal(sent, received), f'{name}: sent {sent}\nreceived {received}'
    assert received.header.stamp.nanosec == 123_456_789
