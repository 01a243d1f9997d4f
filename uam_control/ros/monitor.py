"""The launcher's one ROS participant: it follows /plant_status, in an rclpy context of its
own, for ``uam-case``'s progress line (uam_control.tools.run.progress)."""
from __future__ import annotations

import os
import sys
import time
from typing import Mapping

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray

from uam_control.ros.common import PLANT_STATUS_FIELDS, QOS_LATCHED, TOPICS, labelled_arrays
from uam_control.ros.interface import FASTDDS_PROFILES_VARIABLE


class PlantMonitor:
    """Follows /plant_status from this process (its own rclpy context), for the progress."""

    def __init__(self, env: Mapping[str, str]):
        self.status: dict[str, float] | None = None
        self.ok = False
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
            self.executor.shutdown()
            self.node.destroy_node()
            rclpy.try_shutdown(context=self.ctx)
            self.ok = False
