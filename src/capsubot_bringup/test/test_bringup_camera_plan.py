"""The camera path in the plan: tracker_node beside a supply, the simulated camera beside the
simulator, and what the recorder is told."""
import pytest

from capsubot_bringup.plan import UpOptions, config_directory, plan, resolved_parameters, ros_arguments

SUPPLY = dict(backend='scpi', resource='TCPIP::192.0.2.10::5025::SOCKET')


def by_name(specs):
    return {spec.name: spec for spec in specs}


def declared(recorder):
    from capsubot_bag.recording import parse_declared_topics
    return {d.name: d for d in parse_declared_topics(recorder.parameters['declared_topics'])}


def test_a_tracker_beside_the_supply_reads_its_file_over_the_installed_one(tmp_path):
    camera = tmp_path / 'camera.yaml'
    camera.write_text('tracker_node:\n  ros__parameters:\n    source: /dev/video2\n'
                      '    rail_calibration: rail.yaml\n')
    specs = plan(UpOptions(**SUPPLY, tracker=str(camera), record='bag'), config_directory())
    assert [s.name for s in specs] == ['recorder', 'controller_node', 'tracker_node', 'driver_node']
    tracker = by_name(specs)['tracker_node']
    assert tracker.params_files == (str(config_directory() / 'tracker.yaml'), str(camera.resolve()))
    assert resolved_parameters(tracker)['source'] == '/dev/video2'
    assert tracker.ready_subscriptions == (), 'it opens the camera itself'
    topics = declared(specs[0])
    assert topics['/capsubot/tracking'].reliability == 'reliable', 'tracker_node offers samples QoS'
    assert specs[0].parameters['exclude'] == '^(/image_raw|/camera_info)$'
    without = plan(UpOptions(**SUPPLY, record='bag'), config_directory())
    assert declared(without[0])['/capsubot/tracking'].reliability == 'best_effort', "a lab's own tracker"
    assert 'exclude' not in without[0].parameters


def test_a_video_file_plays_once_the_suites_recorder_and_controller_subscribe(tmp_path):
    video = tmp_path / 'camera.yaml'
    video.write_text('tracker_node:\n  ros__parameters:\n    source: run.mp4\n')
    recorded = by_name(plan(UpOptions(**SUPPLY, tracker=str(video), record='bag'), config_directory()))
    assert recorded['tracker_node'].parameters['play_after_subscribers'] == ['recorder', 'controller_node']
    unrecorded = by_name(plan(UpOptions(**SUPPLY, tracker=str(video)), config_directory()))
    assert unrecorded['tracker_node'].parameters['play_after_subscribers'] == ['controller_node']
    video.write_text('tracker_node:\n  ros__parameters:\n    source: run.mp4\n'
                     '    play_after_subscribers: [lab_logger]\n')
    own = by_name(plan(UpOptions(**SUPPLY, tracker=str(video)), config_directory()))
    assert 'play_after_subscribers' not in own['tracker_node'].parameters, 'the file says whom to wait for'


def test_a_tracker_from_the_installed_file_waits_for_image_raw_in_its_namespace():
    specs = by_name(plan(UpOptions(**SUPPLY, tracker='', namespace='/rail1'), config_directory()))
    tracker = specs['tracker_node']
    assert tracker.params_files == (str(config_directory() / 'tracker.yaml'),)
    assert tracker.ready_subscriptions == ('/rail1/image_raw',)
    assert '__ns:=/rail1' in ros_arguments(tracker)


def test_the_simulated_camera_takes_the_simulators_tracking_name():
    specs = plan(UpOptions(sim_time=True, camera_sim=True, record='bag'), config_directory())
    assert [s.name for s in specs] == ['recorder', 'controller_node', 'tracker_node', 'camera_sim_node',
                                       'sim_node', 'driver_node']
    named = by_name(specs)
    assert named['camera_sim_node'].parameters == {'use_sim_time': True}
    assert named['tracker_node'].parameters == {'use_sim_time': True}
    assert named['camera_sim_node'].ready_subscriptions == ('/capsubot/state',)
    arguments = ros_arguments(named['sim_node'])
    assert arguments[arguments.index('capsubot/tracking:=capsubot/sim_tracking') - 1] == '-r'
    assert '-r' not in ros_arguments(by_name(plan(UpOptions(), config_directory()))['sim_node'])[3:]
    topics = declared(specs[0])
    assert {'/capsubot/state', '/capsubot/sim_tracking', '/capsubot/tracking'} <= set(topics)
    assert all(topics[name].reliability == 'reliable' for name in ('/capsubot/sim_tracking', '/capsubot/tracking'))


def test_a_recorder_exclude_of_the_users_file_stays(tmp_path):
    mine = tmp_path / 'mine.yaml'
    mine.write_text('recorder:\n  ros__parameters:\n    exclude: rosout\n')
    [recorder, *_] = plan(UpOptions(camera_sim=True, record='bag', params_file=str(mine)), config_directory())
    assert 'exclude' not in recorder.parameters
    assert resolved_parameters(recorder)['exclude'] == 'rosout'


@pytest.mark.parametrize('options, field', [
    (dict(tracker=''), 'camera-sim'),
    (dict(**SUPPLY, camera_sim=True), 'camera_sim'),
    (dict(**SUPPLY, tracker='/no/such/camera.yaml'), 'does not exist'),
])
def test_a_tracker_without_frames_is_refused(options, field):
    with pytest.raises(ValueError, match=field):
        UpOptions(**options)


def test_a_tracker_file_must_be_for_the_tracker(tmp_path):
    camera = tmp_path / 'camera.yaml'
    camera.write_text('tracker:\n  ros__parameters:\n    source: /dev/video0\n')
    with pytest.raises(ValueError, match='no section for node /tracker_node'):
        UpOptions(**SUPPLY, tracker=str(camera))


def test_the_simulated_camera_refuses_a_tracker_with_a_source_of_its_own(tmp_path):
    camera = tmp_path / 'camera.yaml'
    camera.write_text('tracker_node:\n  ros__parameters:\n    source: run.mp4\n')
    with pytest.raises(ValueError, match='leave source empty'):
        plan(UpOptions(camera_sim=True, tracker=str(camera)), config_directory())


@pytest.mark.parametrize('backend, values, tracker, camera_sim', [
    ('sim', {'camera_sim': 'true'}, None, True),
    ('scpi', {'tracker': 'true'}, '', False),
    ('scpi', {'tracker_params': 'PARAMS'}, 'PARAMS', False),
    ('scpi', {}, None, False),
])
def test_the_launch_arguments_start_the_tracker(tmp_path, backend, values, tracker, camera_sim):
    from capsubot_bringup.launch_description import ARGUMENTS, options_from_arguments
    params = tmp_path / 'camera.yaml'
    params.write_text('tracker_node:\n  ros__parameters:\n    source: "0"\n')
    arguments = {name: default or '' for name, (default, _) in ARGUMENTS[backend].items()}
    arguments['resource'] = SUPPLY['resource']
    arguments.update({key: str(params) if value == 'PARAMS' else value for key, value in values.items()})
    options = options_from_arguments(backend, arguments)
    assert options.tracker == (str(params) if tracker == 'PARAMS' else tracker)
    assert options.camera_sim is camera_sim
