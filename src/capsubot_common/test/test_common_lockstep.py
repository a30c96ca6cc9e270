"""The lockstep handshake's bookkeeping (capsubot_common.lockstep), without DDS: progress
taken as true only with its messages, horizons, lookahead, unstamped arrivals, writers
that change, leaving, and the clock owner's allowance."""
from capsubot_common.lockstep import FOREVER_NS, ClockGate, Progress, ProgressBook

MS = 1_000_000
SIM, CONTROLLER, DRIVER, DRIVE, RECORDER = ('/sim_node', '/controller_node', '/driver_node',
                                            '/capsubot_drive', '/recorder')
TRACKING, CMD_VEL, PWM, SCHEDULE = ('/capsubot/tracking', '/cmd_vel', '/capsubot/pwm',
                                    '/capsubot/schedule')


def sim(done_ms, tracking=0):
    return Progress(SIM, done_ms * MS, {TRACKING: tracking, '/capsubot/state': 0}, clock_owner=True)


def driver(done_ms, schedules=0, lookahead_ms=100, leaving=False):
    return Progress(DRIVER, done_ms * MS, {SCHEDULE: schedules}, lookahead_ms * MS, leaving=leaving)


def controller_book():
    return ProgressBook(CONTROLLER, [TRACKING, CMD_VEL, SCHEDULE], after_lookahead=True)


def test_nothing_is_done_before_the_clock_owner_reports():
    book = controller_book()
    assert not book.active and book.horizon_ns() is None
    book.record(sim(0))
    assert book.active and book.horizon_ns() == 0


def test_progress_counts_only_once_its_messages_were_taken_whatever_arrives_first():
    book = controller_book()
    book.record(sim(0))
    book.record(sim(50, tracking=12))  # the progress overtook its 12 tracking frames
    assert book.horizon_ns() == 0
    for sequence in range(1, 12):
        book.taken(TRACKING, sequence)
    assert book.horizon_ns() == 0
    book.taken(TRACKING, 12)
    assert book.horizon_ns() == 50 * MS
    book.taken(TRACKING, 13)  # a frame ahead of the next progress changes nothing
    assert book.horizon_ns() == 50 * MS


def test_the_horizon_is_the_least_upstream_progress_plus_its_lookahead():
    book = controller_book()
    book.record(sim(300))
    book.record(driver(40, schedules=2))
    assert book.horizon_ns() is None  # the driver's two schedules are not taken yet
    book.taken(SCHEDULE, 2)
    assert book.horizon_ns() == 140 * MS  # 40 ms + the driver's 100 ms lookahead
    assert book.waiting_for() == (DRIVER, 140 * MS)
    without = ProgressBook(RECORDER, [TRACKING, SCHEDULE])  # takes messages as they come
    without.record(sim(300))
    without.record(driver(40))
    assert without.horizon_ns() == 40 * MS


def test_a_participant_that_publishes_none_of_the_inputs_does_not_bound_the_horizon():
    book = ProgressBook(DRIVER, [PWM])
    book.record(sim(500))
    book.record(Progress(RECORDER, 10 * MS))
    book.record(Progress(CONTROLLER, 200 * MS, {PWM: 0, '/capsubot/controller_status': 4}))
    assert book.upstream() == [CONTROLLER]
    assert book.horizon_ns() == 200 * MS


def test_an_unstamped_message_was_sent_just_after_the_progress_before_it():
    book = controller_book()
    book.record(sim(0))
    # capsubot drive: promises the instant before each send, sends, promises the next.
    book.record(Progress(DRIVE, 50 * MS - 1, {CMD_VEL: 0}))
    book.record(Progress(DRIVE, 100 * MS - 1, {CMD_VEL: 1}))
    book.record(Progress(DRIVE, 150 * MS - 1, {CMD_VEL: 2}))
    assert book.arrival_ns(CMD_VEL, 1) == 50 * MS
    assert book.arrival_ns(CMD_VEL, 2) == 100 * MS
    assert book.arrival_ns(CMD_VEL, 3) == 150 * MS  # not counted yet: sent after 150 ms
    book.taken(CMD_VEL, 2)
    assert book.done_until_ns(DRIVE) == 150 * MS - 1


def test_a_new_writer_takes_over_a_topic_after_the_last_one_left():
    book = controller_book()
    book.record(sim(10_000))
    book.record(Progress(DRIVE, 50 * MS - 1, {CMD_VEL: 0}))
    for sequence in (1, 2, 3):
        book.taken(CMD_VEL, sequence)
    book.record(Progress(DRIVE, 150 * MS, {CMD_VEL: 3}, leaving=True))
    assert book.left == [DRIVE] and DRIVE not in book.participants
    second = '/second_drive'
    book.taken(CMD_VEL, 1)  # its first message overtook its first progress
    book.record(Progress(second, 5000 * MS - 1, {CMD_VEL: 0}))
    book.record(Progress(second, 5050 * MS - 1, {CMD_VEL: 1}))
    assert book.done_until_ns(second) == 5050 * MS - 1
    assert book.arrival_ns(CMD_VEL, 1) == 5000 * MS
    assert book.warnings == []


def test_a_leaving_participant_is_waited_for_until_its_last_messages_are_taken():
    book = ProgressBook(SIM, [SCHEDULE], after_lookahead=True)
    book.record(driver(100, schedules=5, leaving=True))
    assert book.done_until_ns(DRIVER) is None and DRIVER in book.participants
    book.taken(SCHEDULE, 5)
    assert DRIVER not in book.participants and book.left == [DRIVER]


def test_messages_that_never_arrived_are_reported():
    book = controller_book()
    book.record(sim(0))
    book.record(driver(10, schedules=2))
    book.taken(SCHEDULE, 1)
    book.taken(SCHEDULE, 4)
    assert 'message(s) from /driver_node never arrived' in book.warnings[0]
    assert book.warnings[0].startswith(f'{SCHEDULE}: 2 ')


def test_a_second_publisher_at_once_is_reported():
    book = controller_book()
    book.record(sim(0))
    book.record(Progress(DRIVE, 10 * MS, {CMD_VEL: 5}))
    book.taken(CMD_VEL, 5)
    book.taken(CMD_VEL, 1)
    assert 'a new publisher' in book.warnings[0]


def test_forgetting_a_participant_that_disappeared_frees_the_horizon():
    book = controller_book()
    book.record(sim(400))
    book.record(Progress(DRIVE, 50 * MS - 1, {CMD_VEL: 0}))
    assert book.horizon_ns() == 50 * MS - 1
    book.forget(DRIVE)
    assert book.horizon_ns() == 400 * MS


def gate(*required):
    return ClockGate(SIM, required, [SCHEDULE], step_ns=5 * MS)


def test_the_clock_waits_for_every_required_participant_to_start():
    clock = gate(CONTROLLER, DRIVER)
    assert clock.allowance().until_ns < 0 and clock.allowance().bound_by == CONTROLLER
    clock.record(Progress(CONTROLLER, 0, {PWM: 0}))
    assert clock.missing() == [DRIVER]
    clock.record(driver(0, schedules=1))
    assert clock.allowance().reason == f'waiting for the first messages of {DRIVER}'
    clock.book.taken(SCHEDULE, 1)
    allowance = clock.allowance()
    assert allowance.until_ns == 100 * MS  # the driver: 0 + its 100 ms lookahead (and the window)


def test_the_clock_runs_a_lookahead_ahead_of_the_driver_and_a_window_ahead_of_the_others():
    clock = gate()
    assert clock.allowance().until_ns == FOREVER_NS  # nobody to wait for
    clock.record(driver(1000))
    clock.record(Progress(RECORDER, 950 * MS))
    clock.record(Progress(CONTROLLER, 1020 * MS, {PWM: 3}))
    allowance = clock.allowance()
    assert allowance.until_ns == 1050 * MS and allowance.bound_by == RECORDER  # 950 + 100
    clock.record(Progress(RECORDER, 1500 * MS))
    assert clock.allowance().until_ns == 1100 * MS  # the driver: 1000 + 100
    assert clock.allowance().bound_by == DRIVER


def test_a_tool_that_promises_its_next_output_lets_the_clock_run_to_it():
    clock = gate()
    clock.record(Progress(DRIVE, 250 * MS - 1, {CMD_VEL: 4}))
    assert clock.allowance().until_ns == 250 * MS - 1 + 5 * MS  # no driver: the step


def test_a_required_participant_that_leaves_is_no_longer_waited_for():
    clock = gate(CONTROLLER)
    clock.record(Progress(CONTROLLER, 70 * MS, {PWM: 2}, leaving=True))
    assert clock.book.left == [CONTROLLER] and clock.missing() == []
    assert clock.allowance().until_ns == FOREVER_NS


def test_the_clock_waits_for_a_participant_to_hear_from_every_publisher_of_its_inputs():
    # DDS discovers each pair of processes on its own: a driver that has not discovered the
    # controller yet would run on with the clock and never get the commands sent meanwhile.
    clock = gate(CONTROLLER, DRIVER)
    clock.record(Progress(CONTROLLER, 0, {PWM: 0}, inputs=(SCHEDULE,), upstream=(DRIVER,)))
    clock.record(Progress(DRIVER, 0, {SCHEDULE: 0}, 100 * MS, inputs=(PWM,)))
    allowance = clock.allowance()
    assert allowance.until_ns < 0 and allowance.bound_by == DRIVER
    assert allowance.reason == f'waiting for {DRIVER} to hear from {CONTROLLER}'
    clock.record(Progress(DRIVER, 0, {SCHEDULE: 0}, 100 * MS, inputs=(PWM,),
                          upstream=(CONTROLLER,)))
    assert clock.allowance().until_ns == 100 * MS


def test_a_publisher_that_left_need_not_be_heard_from():
    clock = gate()
    clock.record(Progress(CONTROLLER, 0, {PWM: 0}, inputs=(CMD_VEL,)))
    clock.record(Progress(DRIVE, 0, {CMD_VEL: 1}))
    assert clock.book.unheard(CONTROLLER) == [DRIVE]
    clock.record(Progress(DRIVE, 0, {CMD_VEL: 1}, leaving=True))
    assert clock.book.unheard(CONTROLLER) == []


def test_a_book_names_its_upstream_participants_sorted():
    book = ProgressBook(RECORDER, [PWM, CMD_VEL])
    book.record(Progress(DRIVE, 0, {CMD_VEL: 0}))
    book.record(Progress(CONTROLLER, 0, {PWM: 0}))
    book.record(Progress(DRIVER, 0, {SCHEDULE: 0}))
    assert book.upstream() == [DRIVE, CONTROLLER]


def test_a_recorder_does_not_wait_for_a_volatile_message_sent_before_it_matched():
    status = '/capsubot/controller_status'
    controller = Progress(CONTROLLER, 0, {PWM: 0, status: 1})
    strict = ProgressBook(RECORDER, [TRACKING, status])
    strict.record(sim(0))
    strict.record(controller)
    assert strict.horizon_ns() is None  # the first status never comes: it would wait for ever
    book = ProgressBook(RECORDER, [TRACKING, status, SCHEDULE], volatile_inputs=[TRACKING, status])
    book.record(sim(0))
    book.record(controller)
    assert book.horizon_ns() == 0
    book.taken(status, 2)  # its first message taken: from now on the topic counts
    book.record(Progress(CONTROLLER, 50 * MS, {PWM: 0, status: 3}))
    book.record(sim(50))
    assert book.horizon_ns() == 0
    book.taken(status, 3)
    assert book.horizon_ns() == 50 * MS
    book.record(driver(60, schedules=1))  # a transient-local input still waits for its message
    assert book.horizon_ns() is None
