#!/usr/bin/env python3
"""An outside listener, as ``ros2 topic hz TOPIC`` is: one rclpy process subscribing raw to a
topic with ``qos_profile_sensor_data`` (best effort, keep_last 5; what ros2topic's hz asks
for) on a SingleThreadedExecutor, recording the receipt time of every message.

    python bench/listener.py /joint_states OUT.json [--max-seconds 120]

Ends on SIGINT/SIGTERM (or after ``--max-seconds``) and writes OUT.json: ``count``,
``rate_hz`` (messages - 1 over the time from the first to the last one received: the rate
``ros2 topic hz`` prints, averaged over the whole run) and the receipt times' gaps (p50,
p99, max, in ms). The type is the stack's (uam_control.ros.interface).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("topic")
    ap.add_argument("out", type=Path)
    ap.add_argument("--max-seconds", type=float, default=120.0)
    args = ap.parse_args(argv)

    import importlib

    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from rclpy.signals import SignalHandlerOptions

    from uam_control.ros.interface import TOPICS, TOPIC_TYPES
    key = next(k for k, v in TOPICS.items() if v == args.topic)
    pkg, _, name = TOPIC_TYPES[key].split("/")
    msg_type = getattr(importlib.import_module(f"{pkg}.msg"), name)

    stop = []
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *a: stop.append(1))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("outside_listener")
    times: list[float] = []
    node.create_subscription(msg_type, args.topic, lambda m: times.append(time.monotonic()),
                             qos_profile_sensor_data, raw=True)
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    print("listening", flush=True)
    end = time.monotonic() + args.max_seconds
    while not stop and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()
    out = {"topic": args.topic, "count": len(times)}
    if len(times) > 1:
        import numpy as np
        gaps = np.diff(np.array(times)) * 1e3
        out.update({"rate_hz": (len(times) - 1) / (times[-1] - times[0]),
                    "window_s": times[-1] - times[0],
                    "gap_p50_ms": float(np.median(gaps)), "gap_p99_ms": float(np.percentile(gaps, 99)),
                    "gap_max_ms": float(gaps.max())})
    args.out.write_text(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
