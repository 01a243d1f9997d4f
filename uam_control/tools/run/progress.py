"""What ``uam-case`` shows on stderr while a run runs: the run's line (its ROS isolation
and how to watch it) and the simulated time, followed over /plant_status.

:class:`ProgressLine` draws it; the status comes from
:class:`uam_control.ros.monitor.PlantMonitor` (the launcher's one ROS participant).
"""
from __future__ import annotations

import sys
import time
from typing import Mapping

from uam_control.tools.run.dds_profile import FASTDDS_PROFILES_VARIABLE


def announce(label: str, duration: float, env: Mapping[str, str], partition: str | None,
             watch: str | None = None) -> None:
    """The run's first line: what it is, its domain, discovery range and partition, and how
    to watch it from another shell: the recorder's copies under ``watch`` (``ros2 topic hz
    /watch/joint_states``: they add no delivery to the loop), or, joining the partition with the
    run's profile, the loop's own topics (each reader joined costs the loop's tick)."""
    domain = env['ROS_DOMAIN_ID']
    print(f'uam-case: {label}, {duration:g} s, ROS_DOMAIN_ID={domain}, '
          f'discovery {env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}'
          + (f', partition {partition}' if partition else '')
          + (f'; to watch it: ROS_DOMAIN_ID={domain} ros2 topic echo {watch}/joint_states '
             f'(every topic under {watch}, a copy from the recorder)' if watch else '')
          + (f'; to join the loop itself (each reader costs its tick): export ROS_DOMAIN_ID='
             f'{domain} {FASTDDS_PROFILES_VARIABLE}={env[FASTDDS_PROFILES_VARIABLE]}'
             if partition else ''), file=sys.stderr)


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
