"""Observer node: the nonlinear disturbance observer of FONTSM-DOB
(:class:`uam_control.observer.DisturbanceObserver`, eqs. (17)-(19)).

Tick k, in the order of :func:`uam_sim.simulate.simulate`: after the command of tick k-1
(``observer.command(tau_{k-1})``) and the measurements of tick k (``observer.step(q, qd,
Xdd)``) it publishes Phi_hat_k. In lockstep it waits for all three, in tick order; in real
time it updates with each new measurement and the newest command it has.

Publishes
---------
/disturbance_estimate (geometry_msgs/WrenchStamped, STREAM, stamp t_k, frame body)
    force.x, force.z: Phi_hat, the lumped disturbance estimate in force units (N).
/run_status (std_msgs/String, STATUS): only ``failed observer: <reason>``.

Subscribes
----------
/joint_states (sensor_msgs/JointState, STREAM): q, qdot.
/ee_accel (geometry_msgs/AccelStamped, STREAM): Xdd, only with ``controller.dob.form: paper``.
/effort_command (sensor_msgs/JointState, STREAM): the torque commanded at each tick.
/run_status (std_msgs/String, STATUS).

A message that cannot be used is rejected and logged once per kind (common.py, "Bad
messages"). If it is a measurement (/joint_states, /ee_accel) of a tick not yet computed,
in lockstep the observer answers that tick with its last estimate, re-stamped (its state
does not advance over the tick); in real time it skips the tick (the controller holds the
last estimate it has).

Parameters
----------
arm.*, transmission.*, simulation.*, controller.dob.* (Config sections; ``profile`` picks
the shipped defaults). mode, lockstep_timeout, startup_timeout (see common.py).
"""
from __future__ import annotations

import sys

from geometry_msgs.msg import AccelStamped, WrenchStamped
from sensor_msgs.msg import JointState

from uam_control.ros.common import (JOINT_NAMES, MAX_AHEAD, NODE_SECTIONS, TOPICS, MessageError,
                                    RunNode, TickBuffer, accel_xz, check_order,
                                    declare_config, dt_nanoseconds, joint_state_arrays,
                                    run_main, stamp_tick, tick_stamp, wrench_msg)
from uam_control.observer import make_observer


class ObserverNode(RunNode):
    def __init__(self, **kwargs):
        super().__init__('observer', **kwargs)
        cfg = declare_config(self, NODE_SECTIONS['observer'])
        self.dt_ns = dt_nanoseconds(cfg.simulation.dt)
        self.obs = make_observer(cfg)
        self.paper = cfg.controller.dob.form == 'paper'
        self.lockstep = self.run['mode'] == 'lockstep'
        self.buf = TickBuffer(('q', 'Xdd') if self.paper else ('q',))
        self.commands: dict[int, object] = {}
        self.last_k = -1          # last tick computed
        self.last_cmd = -1        # tick of the last command given to the observer
        self.last_msg = None
        self.last_phi = None      # the last estimate (held for a tick whose input was rejected)
        self.waiting_for = '/joint_states from the plant'
        self.pub = self.create_publisher(WrenchStamped, TOPICS['disturbance_estimate'], self.qos)
        self.subscribe(JointState, TOPICS['joint_states'], self._on_joints, self.qos)
        if self.paper:
            self.subscribe(AccelStamped, TOPICS['ee_accel'], self._on_accel, self.qos)
        self.subscribe(JointState, TOPICS['effort_command'], self._on_command, self.qos)
        self.get_logger().info(f'{cfg.controller.dob.form} form, gain l = {list(cfg.controller.dob.gain)}')

    # ------------------------------------------------------------------ inputs
    def _tick(self, stamp, topic: str) -> int | None:
        return self.new_tick(stamp, topic, self.last_k)   # (common.py, "Bad messages")

    def _on_joints(self, msg: JointState) -> None:
        topic = TOPICS['joint_states']
        k = self._tick(msg.header.stamp, topic)
        if k is None:  # the plant re-sent a tick: answer again
            if self.last_msg is not None:
                self.pub.publish(self.last_msg)
            return
        try:
            v = joint_state_arrays(msg, JOINT_NAMES, ('position', 'velocity'), topic)
        except MessageError:
            self._hold(k)
            raise
        self.buf.put(k, 'q', (v['position'], v['velocity'], msg.header.stamp))
        self.touch()
        self._process()

    def _on_accel(self, msg: AccelStamped) -> None:
        topic = TOPICS['ee_accel']
        k = self._tick(msg.header.stamp, topic)
        if k is not None:
            try:
                a = accel_xz(msg, topic)
            except MessageError:
                self._hold(k)
                raise
            self.buf.put(k, 'Xdd', a)
            self.touch()
            self._process()

    def _hold(self, k: int) -> None:
        """Lockstep: tick k's measurement was rejected; answer it with the last estimate."""
        if not self.lockstep or self.last_phi is None or self.exit_code is not None:
            return
        if k - 1 in self.commands:
            self._command(k - 1, self.commands.pop(k - 1))
        self.touch()
        self.log_once('hold', f'tick {k}: a measurement was rejected; answering with the last '
                              'estimate (logged once)')
        self.last_k = k
        self.buf.drop_through(k)
        self.last_msg = wrench_msg(tick_stamp(k, self.dt_ns), self.last_phi)
        self.pub.publish(self.last_msg)

    def _on_command(self, msg: JointState) -> None:
        k = stamp_tick(msg.header.stamp, self.dt_ns, TOPICS['effort_command'])
        if k <= self.last_cmd or k in self.commands:
            return
        if self.lockstep and self.last_k >= 0 and k > self.last_k + MAX_AHEAD:   # (older: above)
            check_order(k, self.last_k, TOPICS['effort_command'])
        self.commands[k] = joint_state_arrays(msg, JOINT_NAMES, ('effort',),
                                              TOPICS['effort_command'])['effort']
        self.touch()
        self._process()

    # ------------------------------------------------------------------ one tick
    def _process(self) -> None:
        if self.exit_code is not None:
            return
        while True:
            if self.lockstep:
                k = self.last_k + 1 if self.last_k >= 0 else self.buf.lowest()
                if k is None or not self.buf.ready(k):
                    return
                if self.last_k >= 0 and k - 1 not in self.commands:
                    return                      # the command of tick k-1 comes first
                if self.last_k < 0 and k > 0:
                    self.get_logger().warning(f'joined the run at tick {k}')
                if self.last_k >= 0:
                    self._command(k - 1, self.commands.pop(k - 1))
            else:
                k = self.buf.newest_ready()
                if k is None:
                    return
                newer = [j for j in self.commands if j > self.last_cmd]
                if newer:
                    j = max(newer)
                    self._command(j, self.commands[j])
                self.commands.clear()
            inputs = self.buf.pop(k)
            self.buf.drop_through(k)
            q, qd, stamp = inputs['q']
            _, phi_hat = self.obs.step(q, qd, inputs.get('Xdd'))
            self.last_k = k
            self.last_phi = phi_hat
            self.last_msg = wrench_msg(stamp, phi_hat)
            self.pub.publish(self.last_msg)

    def _command(self, k: int, tau) -> None:
        self.obs.command(tau)
        self.last_cmd = k
        for j in [j for j in self.commands if j <= k]:
            del self.commands[j]

    def awaiting(self) -> str:
        k = self.last_k + 1
        if self.buf.ready(k) and self.lockstep:
            return f'/effort_command stamped tick {k - 1} from the controller'
        missing = self.buf.missing(k)
        if missing == ['Xdd']:
            return f'/ee_accel stamped tick {k} from the plant'
        return f'/joint_states stamped tick {k} from the plant'


def main(argv=None) -> int:
    return run_main('observer', __doc__.splitlines()[0], lambda: [ObserverNode()], argv)


if __name__ == '__main__':
    sys.exit(main())
