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

With ``interface:=ros2_control`` (real time only, :mod:`uam_control.ros.ros2_control`) the
joint states come on ``joint_states_topic``, the arm's ``joints`` picked by name (other
joints ignored); the command is still the controller's stamped /effort_command (the
robot's command array has no tick).

Parameters
----------
arm.*, transmission.*, simulation.*, controller.dob.* (Config sections; ``profile`` picks
the shipped defaults). mode, lockstep_timeout, startup_timeout (see common.py). interface
(native | ros2_control), joints, joint_states_topic (docs/parameters.md, "The topic
interface").
"""
from __future__ import annotations

import sys

from geometry_msgs.msg import AccelStamped, WrenchStamped
from sensor_msgs.msg import JointState

from uam_control.ros.common import (JOINT_NAMES, NODE_SECTIONS, TOPICS, MessageError,
                                    RunNode, TickBuffer, accel_xz, check_order,
                                    declare_config, dt_nanoseconds, joint_state_arrays,
                                    run_main, stamp_tick, tick_stamp, wrench_msg)
from uam_control.ros.cdr_pack import WrenchCdr
from uam_control.ros.ros2_control import declare_interface


class ObserverNode(RunNode):
    def __init__(self, **kwargs):
        super().__init__('observer', **kwargs)
        cfg = declare_config(self, NODE_SECTIONS['observer'])
        self.dt_ns = dt_nanoseconds(cfg.simulation.dt)
        #: the observer (its kernels), built beside discovery (:meth:`build_core`, below)
        self.obs = None
        self.paper = cfg.controller.dob.form == 'paper'
        # 'cmd' of tick k: the command of tick k-1, (k-1, tau), applied before the step of k
        self.buf = TickBuffer((('q', 'Xdd') if self.paper else ('q',)) + ('cmd',))
        self.last_k = -1          # last tick computed
        self.last_cmd = -1        # tick of the last command given to the observer
        self.last_msg = None
        self._cdr = WrenchCdr()
        self.last_phi = None      # the last estimate (held for a tick whose input was rejected)
        self.waiting_for = '/joint_states from the plant'
        #: the topic interface (uam_control.ros.ros2_control): native or ros2_control
        self.io = declare_interface(self, 'observer')
        self.pub = self.create_publisher(WrenchStamped, TOPICS['disturbance_estimate'], self.qos)
        self.subscribe(JointState, self.io.joint_states_topic, self._on_joints, self.qos)
        if self.paper:
            self.subscribe(AccelStamped, TOPICS['ee_accel'], self._on_accel, self.qos)
        self.subscribe(JointState, TOPICS['effort_command'], self._on_command, self.qos)
        self.get_logger().info(f'{cfg.controller.dob.form} form, gain l = {list(cfg.controller.dob.gain)}')

        def build():
            from uam_control.observer import make_observer
            self.obs = make_observer(cfg)
        self.build_core(build, self._process)

    # ------------------------------------------------------------------ inputs
    def _tick(self, stamp, topic: str) -> int | None:
        # (common.py, "Bad messages"; io.grid: a ros2_control robot's stamp to its tick)
        return self.new_tick(self.io.grid(stamp), topic, self.last_k)

    def _on_joints(self, msg: JointState) -> None:
        topic = self.io.joint_states_topic
        k = self._tick(msg.header.stamp, topic)
        if k is None:  # the plant re-sent a tick: answer again
            if self.last_msg is not None:
                self.pub.publish(self.last_msg)
            return
        try:
            v = self.io.joint_arrays(msg, ('position', 'velocity'), topic)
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
        if not self.sync.holds_on_reject or self.last_phi is None or self.exit_code is not None:
            return
        self._command(self.buf.ticks.get(k, {}).get('cmd'))
        self.touch()
        self.log_once('hold', f'tick {k}: a measurement was rejected; answering with the last '
                              'estimate (logged once)')
        self.last_k = k
        self.buf.drop_through(k)
        self.last_msg = wrench_msg(tick_stamp(k, self.dt_ns), self.last_phi)
        self.pub.publish(self.last_msg)

    def _on_command(self, msg: JointState) -> None:
        topic = TOPICS['effort_command']
        j = stamp_tick(self.io.grid(msg.header.stamp), self.dt_ns, topic)
        if j <= self.last_cmd:
            return                       # applied already (or a re-send of one)
        ahead = self.sync.max_ahead
        if ahead is not None and self.last_k >= 0 and j > self.last_k + ahead:   # (older: above)
            check_order(j, self.last_k, topic, ahead)
        tau = joint_state_arrays(msg, JOINT_NAMES, ('effort',), topic)['effort']
        self.buf.put(j + 1, 'cmd', (j, tau))
        self.touch()
        self._process()

    # ------------------------------------------------------------------ one tick
    def _process(self) -> None:
        """Compute what the tick synchronisation says is next: in lockstep tick k once its
        measurements and the command of tick k-1 are in (the first tick without one); in
        real time the newest measured tick, after the newest command not applied yet."""
        if self.exit_code is not None or not self.core_ready:
            return
        while True:
            nxt = self.sync.next(self.buf, self.last_k, held=('cmd',), first_without=('cmd',))
            if nxt is None:
                return
            k, inputs = nxt
            if self.last_k < 0 and k > 0:
                self.get_logger().warning(f'joined the run at tick {k}')
            self._command(inputs.get('cmd'))
            q, qd, stamp = inputs['q']
            _, phi_hat = self.obs.step(q, qd, inputs.get('Xdd'))
            self.last_k = k
            self.last_phi = phi_hat
            self.last_msg = self.publish_packed(self.pub, self._cdr.pack, wrench_msg, stamp,
                                                phi_hat)

    def _command(self, cmd) -> None:
        """Give the observer the command ``cmd`` = (tick, tau), unless it had it already."""
        if cmd is not None and cmd[0] > self.last_cmd:
            self.obs.command(cmd[1])
            self.last_cmd = cmd[0]

    def awaiting(self) -> str:
        k = self.last_k + 1
        missing = self.buf.missing(k)
        if missing == ['cmd'] and self.sync.holds_on_reject:
            return f'/effort_command stamped tick {k - 1} from the controller'
        missing = [m for m in missing if m != 'cmd']
        if missing == ['Xdd']:
            return f'/ee_accel stamped tick {k} from the plant'
        return f'/joint_states stamped tick {k} from the plant'


def main(argv=None) -> int:
    return run_main('observer', __doc__.splitlines()[0], lambda: [ObserverNode()], argv)


if __name__ == '__main__':
    sys.exit(main())
