"""What ``uam-case`` shows on stderr while a run runs: the run's line (its ROS isolation
and how to watch it) and the simulated time, followed over /plant_status.

:class:`PlantMonitor` is the launcher's one ROS participant, in a context of its own;
rclpy is imported when it is made, so a launcher without progress (``--quiet``,
``run_case(progress=False)``) never loads it, and one that cannot load it runs without
progress.
"""
from __future__ import annotations

import os
import sys
import time
from typing import Mapping

from uam_control.tools.run.dds_profile import FASTDDS_PROFILES_VARIABLE


def announce(label: str, duration: float, env: Mapping[str, str], partition: str | None) -> None:
    """The run's first line: what it is, its domain, discovery range and partition, with the
    line to export to hear it from another shell (``ros2 topic hz``)."""
    print(f'uam-case: {label}, {duration:g} s, ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}, '
          f'discovery {env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}'
          + (f', partition {partition} (to watch it: export ROS_DOMAIN_ID='
             f'{env["ROS_DOMAIN_ID"]} {FASTDDS_PROFILES_VARIABLE}={env[FASTDDS_PROFILES_VARIABLE]})'
             if partition else ''), file=sys.stderr)


class PlantMonitor:
    """Follows /plant_status from this process (its own rclpy context), for the progress."""

    def __init__(self, env: Mapping[str, str]):
        self.status: dict[str, float] | None = None
        self.ok = False
        try:
            import rclpy
            from rclpy.context import Context
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.signals import SignalHandlerOptions
            from std_msgs.msg import Float64MultiArray

            from uam_control.ros.common import PLANT_STATUS_FIELDS, QOS_LATCHED, TOPICS, labelled_arrays
        except ImportError as exc:
            print(f'uam-case: no progress display ({exc})', file=sys.stderr)
            return
        saved = {k: os.environ.get(k) for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID',
                                                FASTDDS_PROFILES_VARIABLE)}
        try:  # the monitor's participant gets the same isolation as the nodes (the profile:
            # when it is the first of this process; Fast DDS reads it once a process)
            for k in saved:
                if env.get(k):
                    os.environ[k] = env[k]
            self.ctx = Context()
            rclpy.init(context=self.ctx, domain_id=int(env['ROS_DOMAIN_ID']),
                       signal_handler_options=SignalHandlerOptions.NO)
            self.node = rclpy.create_node('uam_case_monitor', context=self.ctx,
                                          start_parameter_services=False)

            def on_status(msg):
                try:
                    self.status = {k: float(v[0]) for k, v in
                                   labelled_arrays(msg, PLANT_STATUS_FIELDS, TOPICS['plant_status'])[1].items()}
                except ValueError:
                    pass
            self.node.create_subscription(Float64MultiArray, TOPICS['plant_status'], on_status,
                                          QOS_LATCHED)
            self.executor = SingleThreadedExecutor(context=self.ctx)
            self.executor.add_node(self.node)
            self.ok = True
        except Exception as exc:  # noqa: BLE001 - progress is a convenience
            print(f'uam-case: no progress display ({exc})', file=sys.stderr)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    def wait(self, timeout: float) -> None:
        """Take the status messages that arrive within ``timeout`` s (or just sleep)."""
        if self.ok:
            try:
                self.executor.spin_once(timeout_sec=timeout)
            except Exception:  # noqa: BLE001
                time.sleep(timeout)
        else:
            time.sleep(timeout)

    def close(self) -> None:
        if self.ok:
            import rclpy
            self.executor.shutdown()
            self.node.destroy_node()
            rclpy.try_shutdown(context=self.ctx)
            self.ok = False


class ProgressLine:
    """The simulated time of a run on stderr: one line rewritten on a terminal (at most every
    0.1 s), else a ``progress`` line at most every 0.5 s (logs stay short)."""

    def __init__(self, label: str, duration: float, enabled: bool):
        self.label, self.duration, self.enabled = label, duration, enabled
        self.tty = enabled and sys.stderr.isatty()
        self.last = 0.0
        self.shown = None

    def update(self, status: Mapping[str, float] | None, force: bool = False) -> None:
        if not self.enabled or status is None:
            return
        now = time.monotonic()
        if status.get('t') == self.shown or (not force and now - self.last < (0.1 if self.tty else 0.5)):
            return
        self.last, self.shown = now, status.get('t')
        t = status['t']
        text = f'{self.label}: t = {t:.3f} / {self.duration:.3f} s ({100 * t / self.duration:.0f} %)'
        if status.get('realtime'):
            text += f", on time {int(status['on_time'])}, missing {int(status['missing'])}"
        if self.tty:
            sys.stderr.write('\r  ' + text + '   ')
        else:
            sys.stderr.write('  progress ' + text + '\n')
        sys.stderr.flush()

    def end(self) -> None:
        if self.tty and self.shown is not None:
            sys.stderr.write('\n')
