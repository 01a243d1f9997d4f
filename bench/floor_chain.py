#!/usr/bin/env python3
"""The floor rclpy sets on this machine: the stack's loop with no math and no stack code.

    python bench/floor_chain.py [--ticks 5000] [--mode lockstep|realtime] [--json OUT]

Three processes, as the separate stack: a *plant* publishes a JointState and a WrenchStamped
(stamped with the tick), an *observer* answers the JointState with a WrenchStamped, a
*controller* answers once the JointState, the WrenchStamped and the estimate of the tick are
in with a JointState command, which the observer also takes; the plant then publishes the
next tick (lockstep), or steps on a 1 ms wall-clock period with whatever came (realtime).
Each process: rclpy EventsExecutor driven by ``spin_once``, the stack's QoS (reliable,
keep_last 10 / 1). Prints ticks per second (lockstep) or the share of commands back within
1 ms of their tick's JointState (realtime), measured by the plant, as DESIGN.md 2a did.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def _node(role: str, mode: str, ticks: int) -> None:
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    rclpy.init()
    n = rclpy.create_node(f'floor_{role}')
    q = QoSProfile(depth=10 if mode == 'lockstep' else 1, reliability=ReliabilityPolicy.RELIABLE)
    ex = EventsExecutor()
    ex.add_node(n)

    def js(k, names=('joint_1', 'joint_2', 'joint_3')):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
        m.name = list(names)
        m.position = m.velocity = m.effort = [0.1, 0.2, 0.3]
        return m

    def wr(k):
        m = WrenchStamped()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
        m.wrench.force.x = 1.0
        return m

    def tick(msg):
        return (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) // 1_000_000

    done = []
    if role == 'observer':
        pub = n.create_publisher(WrenchStamped, '/floor_est', q)
        n.create_subscription(JointState, '/floor_js', lambda m: pub.publish(wr(tick(m))), q)
        n.create_subscription(JointState, '/floor_cmd', lambda m: None, q)
        n.create_subscription(JointState, '/floor_end', lambda m: done.append(1), q)
    elif role == 'controller':
        pub = n.create_publisher(JointState, '/floor_cmd', q)
        got: dict[int, set] = {}

        def arrived(name, m):
            k = tick(m)
            s = got.setdefault(k, set())
            s.add(name)
            if len(s) == 3:
                pub.publish(js(k))
                for j in [j for j in got if j <= k]:
                    del got[j]
        n.create_subscription(JointState, '/floor_js', lambda m: arrived('js', m), q)
        n.create_subscription(WrenchStamped, '/floor_w', lambda m: arrived('w', m), q)
        n.create_subscription(WrenchStamped, '/floor_est', lambda m: arrived('est', m), q)
        n.create_subscription(JointState, '/floor_end', lambda m: done.append(1), q)
    else:   # plant
        p_js = n.create_publisher(JointState, '/floor_js', q)
        p_w = n.create_publisher(WrenchStamped, '/floor_w', q)
        p_end = n.create_publisher(JointState, '/floor_end', q)
        sent, back = {}, {}
        state = {'k': 0}

        def send(k):
            sent[k] = time.perf_counter()
            p_js.publish(js(k))
            p_w.publish(wr(k))

        def on_cmd(m):
            k = tick(m)
            back.setdefault(k, time.perf_counter())
            if mode == 'lockstep' and k == state['k'] and k < ticks:
                state['k'] += 1
                send(state['k'])
        n.create_subscription(JointState, '/floor_cmd', on_cmd, q)
        while p_js.get_subscription_count() < 2 or p_w.get_subscription_count() < 1:
            ex.spin_once(timeout_sec=0.05)
        time.sleep(1.0)
        ex.spin_once(timeout_sec=0.1)
        # tick 0 handshake (re-sent until answered), then the run
        while 0 not in back:
            send(0)
            end = time.monotonic() + 0.25
            while 0 not in back and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.01)
        t0 = time.perf_counter()
        if mode == 'lockstep':
            state['k'] = 1
            send(1)
            while state['k'] < ticks:
                ex.spin_once(timeout_sec=1.0)
        else:
            nxt = time.perf_counter()
            for k in range(1, ticks + 1):
                nxt += 1e-3
                send(k)
                while True:
                    left = nxt - time.perf_counter()
                    if left <= 0:
                        break
                    ex.spin_once(timeout_sec=left)
                if time.perf_counter() - nxt > 1e-3:
                    nxt = time.perf_counter()
        wall = time.perf_counter() - t0
        for _ in range(3):
            p_end.publish(js(0))
        ex.spin_once(timeout_sec=0.2)
        lat = [back[k] - sent[k] for k in range(1, ticks + 1) if k in back]
        lat.sort()
        out = {'mode': mode, 'ticks': ticks, 'wall_s': wall, 'ticks_per_s': ticks / wall,
               'within_1ms': sum(1 for x in lat if x <= 1e-3) / ticks,
               'latency_p50_ms': 1e3 * lat[len(lat) // 2] if lat else None}
        print(json.dumps(out), flush=True)
        n.destroy_node()
        rclpy.try_shutdown()
        return
    while not done:
        ex.spin_once(timeout_sec=0.1)
    n.destroy_node()
    rclpy.try_shutdown()


def run(mode: str = 'lockstep', ticks: int = 5000, domain: int | None = None,
        timeout: float = 120.0) -> dict:
    """The three processes, this process waiting; the plant's figures."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if domain is not None:
        env['ROS_DOMAIN_ID'] = str(domain)
    me = [sys.executable, str(Path(__file__).resolve())]
    procs = [subprocess.Popen(me + ['--role', r, '--mode', mode, '--ticks', str(ticks)], env=env,
                              stdout=subprocess.PIPE if r == 'plant' else subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
             for r in ('observer', 'controller', 'plant')]
    try:
        out, _ = procs[2].communicate(timeout=timeout)
        return json.loads(out.decode().strip().splitlines()[-1])
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--role', choices=('plant', 'observer', 'controller'))
    ap.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep')
    ap.add_argument('--ticks', type=int, default=5000)
    ap.add_argument('--json', type=Path)
    args = ap.parse_args(argv)
    if args.role:
        _node(args.role, args.mode, args.ticks)
        return 0
    res = run(args.mode, args.ticks)
    print(json.dumps(res))
    if args.json:
        args.json.write_text(json.dumps(res) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
