"""Pacer (no ROS): how far simulated time runs per wall-clock instant."""
import pytest

from capsubot_sim.pacer import Pacer

MS = 1_000_000


def test_as_fast_as_possible_advances_exactly_one_chunk_on_the_chunk_grid():
    pacer = Pacer(real_time=False, real_time_factor=0.0, chunk_ns=5 * MS)
    assert pacer.target(wall_ns=123, sim_ns=0) == 5 * MS
    assert pacer.target(wall_ns=0, sim_ns=7 * MS) == 10 * MS  # back onto the grid
    assert pacer.wait_s(0, 10 * MS, 11 * MS) == 0.0


def test_real_time_factor_scales_wall_time():
    pacer = Pacer(real_time=False, real_time_factor=2.0, chunk_ns=50 * MS)
    assert pacer.target(wall_ns=1000 * MS, sim_ns=0) == 0  # anchors here
    assert pacer.target(wall_ns=1010 * MS, sim_ns=0) == 20 * MS
    assert pacer.target(wall_ns=1100 * MS, sim_ns=20 * MS) == 50 * MS  # at most up to the chunk end
    # the next sample at 60 ms of simulated time is due at wall 1030 ms
    assert pacer.wait_s(wall_ns=1020 * MS, sim_ns=50 * MS, due_ns=60 * MS) == pytest.approx(0.010)


def test_falling_behind_stops_catching_up():
    pacer = Pacer(real_time=False, real_time_factor=1.0, chunk_ns=10 * MS, max_lag_s=0.1)
    pacer.target(0, 0)
    # 5 s of wall time with the simulation stuck at 0: it does not try to run 5 s at once
    assert pacer.target(5000 * MS, 0) == 10 * MS
    assert pacer.target(5000 * MS, 10 * MS) == 20 * MS
    assert pacer.target(5000 * MS, 100 * MS) == 100 * MS  # caught up with the re-anchored pace


def test_pause_resume_and_end_time():
    pacer = Pacer(real_time=False, real_time_factor=0.0, chunk_ns=5 * MS, end_ns=12 * MS, paused=True)
    assert pacer.target(0, 0) == 0 and pacer.wait_s(0, 0, MS) == 0.1
    pacer.resume()
    assert pacer.target(0, 10 * MS) == 12 * MS
    assert pacer.at_end(12 * MS) and pacer.target(0, 12 * MS) == 12 * MS
    pacer.end_ns = None
    assert pacer.target(0, 12 * MS) == 15 * MS
    pacer.pause()
    assert pacer.target(0, 15 * MS) == 15 * MS


def test_changing_the_factor_re_anchors():
    pacer = Pacer(real_time=False, real_time_factor=1.0, chunk_ns=1000 * MS)
    pacer.target(0, 0)
    assert pacer.target(100 * MS, 0) == 100 * MS
    pacer.set_real_time_factor(10.0)
    assert pacer.target(200 * MS, 100 * MS) == 100 * MS
    assert pacer.target(210 * MS, 100 * MS) == 200 * MS
    with pytest.raises(ValueError, match='real_time_factor'):
        pacer.set_real_time_factor(-1.0)


def test_real_time_follows_the_wall_clock_in_chunks_and_cannot_pause():
    pacer = Pacer(real_time=True, chunk_ns=10 * MS, lead_ns=MS // 2)
    now = 1_797_285_764_594_260_806
    assert pacer.target(now, now - 3 * MS) == now
    assert pacer.target(now, now - 1000 * MS) == (now - 1000 * MS) // (10 * MS) * (10 * MS) + 10 * MS
    # the next sample is computed from lead_ns before its instant
    assert pacer.wait_s(now, now, now + 2 * MS) == pytest.approx(0.0015)
    assert pacer.target(now, now - MS, due_ns=now + 2 * MS) == now
    assert pacer.target(now, now - MS, due_ns=now + MS // 4) == now + MS // 4
    with pytest.raises(ValueError, match='publish_clock'):
        pacer.pause()
    with pytest.raises(ValueError, match='publish_clock'):
        Pacer(real_time=True, paused=True)


def test_a_follower_advances_up_to_the_latest_clock_it_received_never_beyond():
    pacer = Pacer(real_time=False, follow=True, chunk_ns=5_000_000)
    assert pacer.target(123, 0) == 0 and pacer.wait_s(123, 0, 1_000_000) == 0.1  # no clock yet
    pacer.follow_to(12_000_000)
    assert pacer.target(0, 0) == 5_000_000 and pacer.wait_s(0, 0, 1_000_000) == 0.0  # chunked
    assert pacer.target(0, 10_000_000) == 12_000_000
    assert pacer.target(0, 12_000_000) == 12_000_000 and pacer.wait_s(0, 12_000_000, 13_000_000) == 0.1
    pacer.follow_to(3_000_000)  # an older /clock arriving late does not take time back
    assert pacer.followed_ns == 12_000_000
    with pytest.raises(ValueError, match='clock owner'):
        pacer.pause()
    with pytest.raises(ValueError, match='follower'):
        Pacer(real_time=False, follow=True, end_ns=10)


def test_a_follower_simulator_starts_where_the_owners_clock_is():
    from capsubot_sim.simulator import Simulator
    sim = Simulator(state_rate=1000.0, tracking_rate=100.0)
    sim.join_clock(50_000_000_000)
    result = sim.advance(50_010_000_000)
    assert sim.time_ns == 50_010_000_000
    # as a simulator made at that time
    assert list(result.states.time_ns) == [50_000_000_000 + k * 1_000_000 for k in range(11)]
    with pytest.raises(ValueError, match='already run'):
        sim.join_clock(0)
