#!/usr/bin/env python3
"""What a per-tick publication costs: a message object against its packed bytes.

    python bench/publish_cost.py [--n 5000] [--rounds 3] [--hogs 0] [--json OUT]

For each per-tick message kind (the builders of uam_control.ros.messages against the
packers of uam_control.ros.cdr_pack, on the same numbers):

* *build + serialize*: the message object made and serialized (rclpy's serialize_message:
  what rclpy does to an object before the DDS write), against *pack*: its bytes packed from
  the numbers; in this process, no DDS.
* *publish*: ``Publisher.publish`` of the object made beforehand (rclpy's conversion and the
  DDS write), against ``publish`` of the bytes (rclpy's
  raw publish), with one reliable reader in another process (raw, as the recorder).

Microseconds per message, the fastest of ``--rounds`` rounds of ``--n`` each (the rounds take
the kinds in turn). With ``--hogs N``, N CPU-bound processes run beside it. The figures go to
the JSON file (results/bench/publish_cost.json by default), which bench/side_by_side.py
renders.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import RESULTS, CpuHogs, local_ros_env, machine, write_json  # noqa: E402

TOPIC = '/bench_publish_cost_'


def _kinds():
    """name -> (message type, build(), pack()) on one set of numbers."""
    import numpy as np
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from uam_control.ros import cdr_pack as cdr
    from uam_control.ros import messages as m
    from uam_control.ros.common import CONTROLLER_STATE_FIELDS, JOINT_NAMES
    st = Time(sec=3, nanosec=1_000_000)
    v2, v3 = np.array([0.1, -0.2]), np.array([0.3, 0.2, 0.1])
    odo = SimpleNamespace(position=v3, quaternion=np.array([1.0, 0.0, 0.0, 0.0]), velocity=v3,
                          rate=v3)
    state = {name: (0.5 if n == 1 else np.full(n, 0.25)) for name, n in CONTROLLER_STATE_FIELDS}
    row = {'q_d': v3, 'X_d': v2, 'qd_d': v3, 'Xd_d': v2, 'qdd_d': v3, 'Xdd_d': v2}
    w, j, lab, ref, veh = (cdr.WrenchCdr(), cdr.JointStateCdr(JOINT_NAMES),
                           cdr.LabelledCdr('fontsm_dob', CONTROLLER_STATE_FIELDS),
                           cdr.ReferenceCdr(), cdr.VehicleCdr())
    return {
        'WrenchStamped': (WrenchStamped, lambda: m.wrench_msg(st, v2), lambda: w.pack(st, v2)),
        'JointState': (JointState, lambda: m.joint_state_msg(st, JOINT_NAMES, v3, v3, v3),
                       lambda: j.pack(st, v3, v3, v3)),
        'Float64MultiArray (controller state)': (
            Float64MultiArray, lambda: m.labelled_msg('fontsm_dob', CONTROLLER_STATE_FIELDS, state),
            lambda: lab.pack(state)),
        'JointTrajectory (/reference)': (JointTrajectory, lambda: m.reference_msg(st, row),
                                         lambda: ref.pack(st, row)),
        'Odometry and Imu': (Odometry, lambda: m.vehicle_msgs(st, odo, v3, v3),
                             lambda: veh.pack(st, odo, v3, v3)),
    }


def _per_msg_us(fn, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return 1e6 * (time.perf_counter() - t0) / n


def _reader(names: list[str], seconds: float) -> None:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    kinds = _kinds()
    rclpy.init()
    node = rclpy.create_node('bench_publish_cost_reader')
    q = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    subs = [node.create_subscription(kinds[k][0], f'{TOPIC}{i}', lambda _m: None, q, raw=True)
            for i, k in enumerate(names)]
    print('ready', flush=True)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):   # (SIGINT: the bench is done)
        return
    del subs
    node.destroy_node()
    rclpy.try_shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--n', type=int, default=5000, help='messages per kind and round')
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--hogs', type=int, default=0, help='CPU-bound processes beside it')
    ap.add_argument('--json', type=Path, default=RESULTS / 'publish_cost.json')
    ap.add_argument('--reader', nargs=2, metavar=('KINDS', 'SECONDS'), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.reader:
        _reader(args.reader[0].split('|'), float(args.reader[1]))
        return 0
    if args.n < 1 or args.rounds < 1 or args.hogs < 0:
        ap.error('--n and --rounds must be at least 1, --hogs at least 0')
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    mach = machine()
    print(f"machine: {mach['cpu']}, {mach['cores']} cores, load average {mach['loadavg_at_start']}")
    kinds = _kinds()
    names = list(kinds)
    env = local_ros_env()
    best = {k: {} for k in names}

    def keep(k, what, us):
        best[k][what] = min(us, best[k].get(what, float('inf')))

    with CpuHogs(args.hogs):
        reader = subprocess.Popen([sys.executable, __file__, '--reader', '|'.join(names),
                                   str(120 + 10 * args.rounds * args.n / 1000)],
                                  env=env, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL)
        try:
            reader.stdout.readline()
            os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
            rclpy.init()
            node = rclpy.create_node('bench_publish_cost')
            q = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
            pubs = {k: node.create_publisher(kinds[k][0], f'{TOPIC}{i}', q)
                    for i, k in enumerate(names)}
            t_end = time.monotonic() + 30
            while min(p.get_subscription_count() for p in pubs.values()) < 1:
                if time.monotonic() > t_end:
                    raise SystemExit('publish_cost: the reader did not match within 30 s')
                rclpy.spin_once(node, timeout_sec=0.05)
            time.sleep(1.0)
            for rnd in range(args.rounds):
                for k in names:
                    _, build, pack = kinds[k]

                    def serialized(build=build):
                        out = build()
                        return [serialize_message(x) for x in out] if isinstance(out, tuple) \
                            else serialize_message(out)
                    keep(k, 'build_serialize_us', _per_msg_us(serialized, args.n))
                    keep(k, 'pack_us', _per_msg_us(pack, args.n))
                    msg, data = build(), pack()
                    pub = pubs[k]
                    if isinstance(msg, tuple):       # (the Odometry of the pair)
                        msg, data = msg[0], data[0]
                    keep(k, 'publish_object_us', _per_msg_us(lambda: pub.publish(msg), args.n))
                    keep(k, 'publish_bytes_us', _per_msg_us(lambda: pub.publish(data), args.n))
                    rclpy.spin_once(node, timeout_sec=0.2)     # (the reader catches up)
                print(f'round {rnd + 1}/{args.rounds} done', flush=True)
            node.destroy_node()
            rclpy.try_shutdown()
        finally:
            reader.send_signal(signal.SIGINT)
            try:
                reader.wait(10)
            except subprocess.TimeoutExpired:
                reader.kill()
                reader.wait()
    print(f"\n{'message':40s} {'build+serialize':>16s} {'pack':>7s} {'publish object':>15s} "
          f"{'publish bytes':>14s}  (us a message)")
    for k in names:
        b = best[k]
        print(f"{k:40s} {b['build_serialize_us']:16.1f} {b['pack_us']:7.1f} "
              f"{b['publish_object_us']:15.1f} {b['publish_bytes_us']:14.1f}")
    write_json(args.json, {'bench': 'publish_cost', 'machine': mach, 'n': args.n,
                           'rounds': args.rounds, 'hogs': args.hogs,
                           'loadavg_at_end': list(os.getloadavg()), 'kinds': best})
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
