"""`capsubot track VIDEO --out BAG`: a lab's video of a run to a bag of capsubot/tracking.

The tracker's settings come from the same parameter file a live tracker_node reads
(`--params camera.yaml`, its tracker_node section), `--rail-calibration` and `--camera-info`
over it. Heavy imports (OpenCV, numpy) happen inside the command so `capsubot --help` stays
fast.
"""
from __future__ import annotations

import argparse
import sys

from capsubot_common import names
from capsubot_common.arguments import bounded_float

EXIT_WRITTEN, EXIT_FAILED = 0, 1


def add_subcommands(subparsers) -> None:
    """Add `capsubot track` to the `capsubot` parser."""
    track = subparsers.add_parser(
        'track', help='track the markers in a video of a run into a bag of capsubot/tracking',
        description='Track the housing and core markers in a video file (mp4, avi, mkv...) and write '
                    'a rosbag2 MCAP bag with capsubot/tracking (m along the rail, one message per '
                    'frame with both markers), stamped with the frame times from the container (or '
                    '--fps). With --run BAG (a recording of the same run) and --start-time, the run\'s '
                    'messages are copied in, so `capsubot analyze` and `capsubot identify` read the '
                    'result as a run with a live tracker. Exit status 1 when nothing could be written '
                    'or the video is truncated (the bag then holds the frames before the damage).')
    track.add_argument('video', metavar='VIDEO', help='the video file')
    track.add_argument('--out', required=True, metavar='BAG', help='bag directory to create')
    track.add_argument('--csv', metavar='FILE', help='also write every frame: frame, time_s, housing_m, '
                                                     'core_m (empty where not measured), problem')
    track.add_argument('--fps', type=bounded_float(0.0, 100_000.0, unit='Hz'), metavar='HZ',
                       help="time frame k at k / fps instead of the container's times (a phone's "
                            'slow-motion video: its capture rate)')
    track.add_argument('--preview', metavar='FILE',
                       help='annotated preview: FILE.png, a strip of frames spread over the video; '
                            'FILE.mp4 or FILE.avi, every frame (slower)')
    track.add_argument('--params', metavar='FILE',
                       help='ROS parameter file with a tracker_node section (dictionary, ids, marker '
                            'sides, rail_calibration, camera_info_file, ...), as tracker_node reads it')
    track.add_argument('--rail-calibration', metavar='FILE', help='rail calibration YAML (over --params)')
    track.add_argument('--camera-info', metavar='FILE', help='camera calibration YAML (over --params)')
    track.add_argument('--run', metavar='BAG', help='bag recorded of the same run (capsubot up --record): '
                                                    'its messages are copied, its tracking replaced')
    track.add_argument('--start-time', type=bounded_float(0.0, low_inclusive=True, unit='s'), default=0.0,
                       metavar='S', help="time of the video's first frame in the run's clock (default 0)")
    names.add_namespace_option(track, 'write NS/capsubot/tracking')
    track.add_argument('--no-progress', action='store_true', help='no progress bar')
    track.set_defaults(func=_track)


def _track(args: argparse.Namespace) -> int:
    from capsubot_bag import rosbag2
    from capsubot_tracker.calibration_files import CalibrationFileError
    from capsubot_tracker.tracker_parameters import NODE_ONLY, tracker_config, values_from_file
    from capsubot_tracker.video import VideoError
    from capsubot_tracker.video_bag import TrackVideoError, TrackVideoJob, track_video

    try:
        values = values_from_file(args.params, args.namespace)
        if values['use_camera_info']:
            raise ValueError(f'{args.params}: use_camera_info is for a live camera_info topic; give the '
                             'lens to capsubot track as camera_info_file or --camera-info')
        if args.rail_calibration:
            values['rail_calibration'] = args.rail_calibration
        if args.camera_info:
            values['camera_info_file'] = args.camera_info
        ignored = [name for name in NODE_ONLY if name in ('source', 'fps') and values[name]]
        if ignored:
            print(f'capsubot track: note: {", ".join(ignored)} of {args.params} apply to tracker_node '
                  'only (the video is VIDEO, its rate --fps)', file=sys.stderr)
        config = tracker_config(values)
        job = TrackVideoJob(args.video, args.out, fps=args.fps, csv=args.csv, preview=args.preview,
                            run=args.run, start_time=args.start_time, namespace=args.namespace,
                            frame_id=values['frame_id'], progress=not args.no_progress)
        report = track_video(job, config)
    except (ValueError, CalibrationFileError, VideoError, TrackVideoError, rosbag2.BagError, OSError) as error:
        print(f'capsubot track: {error}', file=sys.stderr)
        return EXIT_FAILED
    print(report.summary())
    return EXIT_FAILED if report.truncated else EXIT_WRITTEN
