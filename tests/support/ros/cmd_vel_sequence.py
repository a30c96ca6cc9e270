"""An outside /cmd_vel publisher, as a user's script would be (test helper, run as a process).

Waits until each NODE (default controller_node) subscribes to /cmd_vel, sends COUNT distinct
geometry_msgs/Twist (linear.x = VELOCITY, angular.z = FIRST + the message's index) at RATE Hz, and
exits right after the last one once every matched reliable subscriber acknowledged it
(Publisher.wait_for_all_acked). Prints one JSON line: sent, acked, first/last send times (ns).

    python cmd_vel_sequence.py [--count 200] [--rate 20] [--velocity 0.01] [--first 0] [--wait-for NODE ...]
"""
from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--count', type=int, default=200)
    parser.add_argument('--rate', type=float, default=20.0)
    parser.add_argument('--velocity', type=float, default=0.01)
    parser.add_argument('--first', type=int, default=0)
    parser.add_argument('--wait-for', nargs='+', default=['controller_node'])
    parser.add_argument('--timeout', type=float, default=60.0)
    parser.add_argument('--namespace', default='/', help='publish NS/cmd_vel (a relative name)')
    args = parser.parse_args(argv)

    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.duration import Duration
    rclpy.init()
    node = rclpy.create_node('cmd_vel_sequence', namespace=args.namespace)
    publisher = node.create_publisher(Twist, 'cmd_vel', 10)
    topic = publisher.topic_name
    deadline = time.monotonic() + args.timeout
    while not set(args.wait_for) <= {info.node_name
                                     for info in node.get_subscriptions_info_by_topic(topic)}:
        if time.monotonic() > deadline:
            print(json.dumps({'error': f'{args.wait_for} did not subscribe to {topic}'}), flush=True)
            return 1
        time.sleep(0.02)
    while publisher.get_subscription_count() == 0:  # the controller's reader matched here too
        time.sleep(0.01)
    start = time.monotonic()
    times = []
    for index in range(args.count):
        target = start + index / args.rate
        time.sleep(max(0.0, target - time.monotonic()))
        message = Twist()
        message.linear.x = args.velocity
        message.angular.z = float(args.first + index)
        times.append(time.time_ns())
        publisher.publish(message)
    acked = publisher.wait_for_all_acked(Duration(seconds=10.0))
    print(json.dumps({'sent': args.count, 'acked': acked, 'first_ns': times[0], 'last_ns': times[-1],
                      'subscribers': publisher.get_subscription_count()}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0 if acked else 1


if __name__ == '__main__':
    sys.exit(main())
