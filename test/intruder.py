"""A stray participant for the loop-integrity tests (test_integrity.py), run as a process.

``python intruder.py pub TOPIC --tick K --seconds S [--rate HZ]``
    Publish messages of the stack's type of TOPIC (/effort_command, /joint_states,
    /contact_wrench, /reference), stamped with tick K (dt 1 ms) and values no node of a run
    would send, for S s, as ``ros2 topic pub`` from another shell would. Node name
    ``intruder``. Prints ``published N, matched M`` (the most subscriptions it matched).

``python intruder.py echo TOPIC --seconds S``
    Listen to TOPIC (sensor_msgs/JointState), best effort, for S s or until SIGINT, as
    ``ros2 topic echo`` from another shell would (node name ``watcher``). Prints
    ``listening`` once subscribed, ``matched`` when it first matches a publisher, then ``received N, ticks A..B, in order B, matched M`` (M
    the most publishers it matched; A..B the ticks of the stamps, -1 for none).

``python intruder.py param NODE NAME VALUE [NAME VALUE ...]``
    Call NODE's set_parameters service once per parameter (as ``ros2 param set`` does)
    and print one line per parameter: ``NAME: successful`` or ``NAME: refused: REASON``.
"""
from __future__ import annotations

import argparse
import sys
import time


def _stamp(k: int):
    from builtin_interfaces.msg import Time
    return Time(sec=k // 1000, nanosec=(k % 1000) * 1_000_000)


def _message(topic: str, k: int):
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    if topic in ('/effort_command', '/joint_states'):
        m = JointState()
        m.header.stamp = _stamp(k)
        m.name = ['joint_1', 'joint_2', 'joint_3']
        m.position, m.velocity, m.effort = [0.3, -0.2, 0.1], [0.0] * 3, [1.5, -2.5, 0.5]
        return m
    if topic == '/contact_wrench':
        m = WrenchStamped()
        m.header.stamp, m.header.frame_id = _stamp(k), 'body'
        m.wrench.force.x, m.wrench.force.z = 5.0, -5.0
        return m
    if topic == '/reference':
        m = JointTrajectory()
        m.header.stamp = _stamp(k)
        m.joint_names = ['joint_1', 'joint_2', 'joint_3', 'gripper_x', 'gripper_z']
        p = JointTrajectoryPoint(positions=[0.1] * 5, velocities=[0.0] * 5,
                                 accelerations=[0.0] * 5)
        m.points = [p]
        return m
    raise SystemExit(f'intruder: no message for {topic}')


def publish(args) -> int:
    import rclpy
    from rclpy.node import Node
    rclpy.init()
    node = Node('intruder')
    msg = _message(args.topic, args.tick)
    pub = node.create_publisher(type(msg), args.topic, 10)
    n = matched = 0
    t_end = time.monotonic() + args.seconds
    while time.monotonic() < t_end:
        pub.publish(msg)
        n += 1
        matched = max(matched, pub.get_subscription_count())
        rclpy.spin_once(node, timeout_sec=1.0 / args.rate)
    print(f'published {n}, matched {matched}', flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def echo(args) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = Node('watcher')
    ticks = []
    sub = node.create_subscription(JointState, args.topic, lambda m: ticks.append(
        m.header.stamp.sec * 1000 + m.header.stamp.nanosec // 1_000_000), qos_profile_sensor_data)
    print('listening', flush=True)
    matched = 0
    t_end = time.monotonic() + args.seconds
    try:
        while time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.02)
            count = sub.get_publisher_count()
            if count and not matched:
                print('matched', flush=True)
            matched = max(matched, count)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass     # SIGINT: the end of the watch, as Ctrl-C on ros2 topic echo
    print(f'received {len(ticks)}, ticks {min(ticks, default=-1)}..{max(ticks, default=-1)}, '
          f'in order {ticks == sorted(ticks)}, matched {matched}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def set_params(args) -> int:
    import rclpy
    from rcl_interfaces.srv import SetParameters
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    rclpy.init()
    node = Node('param_setter')
    client = node.create_client(SetParameters, f'{args.node}/set_parameters')
    if not client.wait_for_service(timeout_sec=20.0):
        print(f'no service {args.node}/set_parameters', flush=True)
        return 1
    pairs = list(zip(args.pairs[::2], args.pairs[1::2]))
    for name, text in pairs:
        try:
            value = float(text) if text not in ('true', 'false') else text == 'true'
        except ValueError:
            value = text
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        fut = client.call_async(req)
        rclpy.spin_until_future_complete(node, fut, timeout_sec=20.0)
        if not fut.done():
            print(f'{name}: no answer', flush=True)
            continue
        res = fut.result().results[0]
        print(f'{name}: successful' if res.successful else f'{name}: refused: {res.reason}',
              flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='intruder')
    sub = p.add_subparsers(dest='cmd', required=True)
    a = sub.add_parser('pub')
    a.add_argument('topic')
    a.add_argument('--tick', type=int, required=True)
    a.add_argument('--seconds', type=float, required=True)
    a.add_argument('--rate', type=float, default=50.0)
    e = sub.add_parser('echo')
    e.add_argument('topic')
    e.add_argument('--seconds', type=float, required=True)
    b = sub.add_parser('param')
    b.add_argument('node')
    b.add_argument('pairs', nargs='+')
    args = p.parse_args(argv)
    return {'pub': publish, 'echo': echo, 'param': set_params}[args.cmd](args)


if __name__ == '__main__':
    sys.exit(main())
