"""Controller node: FONTSM-DOB, FONTSM or PD-LESO (:func:`uam_control.controllers.make_controller`).

Tick k: with the measurements of tick k (q, qdot, F_e), the reference of tick k (point k
of the latched ``/plan``, which the planner publishes once at start: the planner is not on
the critical path of a tick) and, for FONTSM-DOB, the observer's Phi_hat_k, it runs
``controller.step`` and publishes the command, stamped t_k, first, then (only while anyone
subscribes to it) its state. In lockstep it computes every tick in order once all its
inputs are in; in real time it computes the newest tick whose measurements (joint states,
contact wrench) are in, skipping older ones, with the newest estimate it has (held,
possibly from an earlier tick). Beyond the last point of the plan the reference holds
that point (the planner's plan covers the run's ``duration``, ending with the held goal).

Publishes
---------
/effort_command (sensor_msgs/JointState, STREAM, stamp t_k)
    joint_1..3 effort: motor torque command tau_k (N m, before the plant's saturation).
/controller_state (std_msgs/Float64MultiArray, STREAM; built and sent only while someone
    subscribes: the recorder, a monitor, the plant writing its log)
    A 1 x 20 array; dim[0].label is the algorithm, dim[1].label the columns:
    k, t (s), X_d.x/.z (m, planned), X_r.x/.z (m, impedance-shaped reference), u.x/.z (N,
    Cartesian control), s.x/.z (sliding variable; 0 for PD-LESO), phi_hat.x/.z (N,
    disturbance estimate used: the observer's for FONTSM-DOB, the LESO's for PD-LESO, 0 for
    FONTSM), w_hat.x/.z (m/s^2, the same in acceleration units), q_d.1..3 (rad), tau.1..3 (N m).
/run_status (std_msgs/String, STATUS): only ``failed controller: <reason>``.

Bad messages and the safe command
---------------------------------
A message that cannot be used is rejected and logged once per kind (common.py, "Bad
messages"). If it is a measurement (/joint_states, /contact_wrench) of a tick not yet
computed, that tick cannot be computed: in lockstep the controller answers it with its
*held command*, the last command it computed from valid inputs, re-stamped with the tick
(its states do not advance: the fractional integrals, the LESO and the impedance filter
skip the tick). At most ``hold_limit`` s of consecutive held ticks (default 0.05 s); after
that it sends nothing, so a persistent fault ends the run through the plant's lockstep
timeout instead of holding a stale torque for ever. Before its first valid tick it has no
command to hold and sends nothing (the plant holds its start-up torque). In real time it
sends nothing for such a tick: the plant holds the last command and, past its
``command_watchdog``, applies its safe torque (see the plant node). A rejected
/disturbance_estimate of a tick is replaced by the last valid one (zero-order hold), in
both modes. A rejected /plan is not used (the controller keeps the plan it has, or, with
none, waits for one: no tick is computed without a reference). A command that would not
be finite (the core's inputs are checked; this is a diverged state) is never sent: the run
ends with exit 1 naming it.

Subscribes
----------
/joint_states (sensor_msgs/JointState, STREAM), /contact_wrench (geometry_msgs/WrenchStamped,
STREAM), /plan (trajectory_msgs/JointTrajectory, LATCHED), /disturbance_estimate
(geometry_msgs/WrenchStamped, STREAM; FONTSM-DOB only), /run_status (std_msgs/String, STATUS),
/odometry (nav_msgs/Odometry, STREAM; ``reference.frame: world`` only: the plan is then the
world's, and tick k's reference is it mapped into the arm's frame at tick k's odometry,
:func:`uam_control.base_motion.to_body`, through ``reference.compensation_time_constant``'s
low-pass, :class:`uam_control.base_motion.PoseFilter`; in real time the newest odometry is
held, as an estimate; a rejected one is replaced by the last valid one).

The ros2_control interface (``interface:=ros2_control``, real time only)
--------------------------------------------------------------------------
Instead of /joint_states with exactly joint_1..3 and /contact_wrench: ``joint_states_topic``
(sensor_msgs/JointState, the arm's ``joints`` picked by name, other joints ignored) and
``wrench_topic`` (geometry_msgs/WrenchStamped of frame ``wrench_frame``); the command goes
first as std_msgs/Float64MultiArray on ``command_topic`` in ``command_joints`` order, then
stamped on /effort_command while anyone subscribes (the observer, a recorder). See
:mod:`uam_control.ros.ros2_control`.

Parameters
----------
controller.algorithm (string: fontsm_dob, fontsm or pd_leso) and the other Config sections
arm.*, transmission.*, simulation.*, impedance.*, controller.*, reference.*, vehicle.*
(``profile`` picks the shipped defaults; vehicle.arm_mount places the arm's frame on the
vehicle for a world-frame reference). mode, lockstep_timeout, startup_timeout (see common.py). hold_limit (double, s,
0.05): the longest run of held commands (above). interface (native | ros2_control), joints,
command_joints, joint_states_topic, wrench_topic, wrench_frame, command_topic
(docs/parameters.md, "The topic interface").
"""
from __future__ import annotations

import sys

import numpy as np
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from uam_control import base_motion, registry
from uam_control.config import ConfigError
from uam_control.ros.common import (CONTROLLER_STATE_FIELDS, JOINT_NAMES, NODE_SECTIONS,
                                    QOS_LATCHED, QOS_STREAM, TOPICS, MessageError, RunNode,
                                    TickBuffer, declare, declare_config, dt_nanoseconds,
                                    joint_state_msg, labelled_msg,
                                    run_main, tick_stamp, wrench_xz)
from uam_control.ros.cdr_pack import JointStateCdr, LabelledCdr
from uam_control.ros.messages import PlanTable, odometry_arrays
from uam_control.ros.ros2_control import declare_interface

_SOURCES = {'q': '/joint_states from the plant', 'F_e': '/contact_wrench from the plant',
            'ref': '/plan from the planner', 'phi_hat': '/disturbance_estimate from the observer',
            'odom': "/odometry from the plant (reference.frame world: the plant's engine must be uam)"}


class ControllerNode(RunNode):
    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        cfg = declare_config(self, NODE_SECTIONS['controller'])
        self.dt = cfg.simulation.dt
        self.dt_ns = dt_nanoseconds(self.dt)
        self.algorithm = cfg.controller.algorithm
        #: the controller (its kernels), built beside discovery (:meth:`build_core`, below)
        self.ctrl = None
        self.uses_observer = registry.uses_observer(self.algorithm)
        #: reference.frame world: the plan is the world's, mapped into the arm's frame at each
        #: tick's /odometry (uam_control.base_motion, as simulate_ticks does)
        self.world = cfg.reference.frame == 'world'
        self.mount3 = base_motion.mount_vector(cfg.vehicle.arm_mount) if self.world else None
        self.pose = (base_motion.PoseFilter(cfg.reference.compensation_time_constant, cfg.simulation.dt)
                     if self.world else None)
        self.held_inputs = ('phi_hat',) + (('odom',) if self.world else ())
        self.buf = TickBuffer(('q', 'F_e') + (('phi_hat',) if self.uses_observer else ())
                              + (('odom',) if self.world else ()))
        self.plan: PlanTable | None = None
        self.last_k = -1
        self.last_out = ()
        hold_limit = declare(self, 'hold_limit', 0.05,
                             'longest run of held commands after rejected measurements (s)')
        if isinstance(hold_limit, bool) or not isinstance(hold_limit, (int, float)) \
                or not hold_limit >= 0:
            raise ConfigError(f'hold_limit = {hold_limit!r}: must be a number >= 0 (s)')
        self.hold_ticks = int(round(hold_limit / self.dt))
        self.last_tau = None      # the last command computed from valid inputs
        self.last_valid: dict = {}  # the last valid estimate (for a rejected one)
        self.held_run = 0         # consecutive held ticks
        self.held_total = 0
        self.waiting_for = '/joint_states from the plant'
        #: the topic interface (uam_control.ros.ros2_control): native or ros2_control
        self.io = io = declare_interface(self, 'controller')
        self.sources = dict(_SOURCES, q=f'{io.joint_states_topic} from the plant',
                            F_e=f'{io.wrench_topic} from the plant')
        q = self.qos
        #: ros2_control: the robot's command (Float64MultiArray); native: None
        self.pub_robot = self.create_publisher(Float64MultiArray, io.command_topic, q) \
            if io.ros2_control else None
        self.pub_cmd = self.create_publisher(JointState, TOPICS['effort_command'], q)
        self.pub_state = self.create_publisher(Float64MultiArray, TOPICS['controller_state'],
                                               QOS_STREAM)
        #: the command and the state packed to their bytes (uam_control.ros.cdr_pack)
        self._cdr_cmd = JointStateCdr(JOINT_NAMES, ('effort',))
        self._cdr_state = LabelledCdr(self.algorithm, CONTROLLER_STATE_FIELDS)
        self.subscribe(JointState, io.joint_states_topic, self._on_joints, q)
        self.subscribe(WrenchStamped, io.wrench_topic, self._on_wrench, q)
        self.subscribe(JointTrajectory, TOPICS['plan'], self._on_plan, QOS_LATCHED)
        if self.uses_observer:
            self.subscribe(WrenchStamped, TOPICS['disturbance_estimate'], self._on_estimate, q)
        if self.world:
            from nav_msgs.msg import Odometry
            self.subscribe(Odometry, TOPICS['odometry'], self._on_odometry, q)
        self.get_logger().info(f'{self.algorithm}'
                               + (' (with /disturbance_estimate)' if self.uses_observer else '')
                               + (', reference in the world frame (from /odometry)' if self.world else ''))

        def build():
            from uam_control.controllers import Reference, make_controller
            ctrl = make_controller(cfg, self.algorithm)
            ctrl.reset()
            self.Reference, self.ctrl = Reference, ctrl
        # (done: any tick already in, a node that joined a running run)
        self.build_core(build, self._process)

    # ------------------------------------------------------------------ inputs
    def _tick(self, stamp, topic: str) -> int | None:
        # (common.py, "Bad messages"; io.grid: a ros2_control robot's stamp to its tick)
        return self.new_tick(self.io.grid(stamp), topic, self.last_k)

    def _on_joints(self, msg: JointState) -> None:
        topic = self.io.joint_states_topic
        k = self._tick(msg.header.stamp, topic)
        if k is None:  # the plant re-sent a tick: answer again with the last command
            for pub, out in self.last_out:
                pub.publish(out)
            return
        try:
            v = self.io.joint_arrays(msg, ('position', 'velocity'), topic)
        except MessageError:
            self._hold(k, topic)
            raise
        self.buf.put(k, 'q', (v['position'], v['velocity'], msg.header.stamp))
        self._arrived(k)

    def _on_wrench(self, msg: WrenchStamped) -> None:
        topic = self.io.wrench_topic
        k = self._tick(msg.header.stamp, topic)
        if k is not None:
            try:
                f = self.io.wrench_xz(msg, topic)
            except MessageError:
                self._hold(k, topic)
                raise
            self.buf.put(k, 'F_e', f)
            self._arrived(k)

    def _on_plan(self, msg: JointTrajectory) -> None:
        self.plan = PlanTable(msg, TOPICS['plan'])    # (a MessageError: rejected, not used)
        self.get_logger().info(f'plan of {self.plan.n} ticks')
        self._process()     # (not touch(): a plan is no tick; the start-up limit still holds)

    def _on_estimate(self, msg: WrenchStamped) -> None:
        self._held_input(msg, TOPICS['disturbance_estimate'], 'phi_hat', wrench_xz)

    def _on_odometry(self, msg) -> None:
        self._held_input(msg, TOPICS['odometry'], 'odom', odometry_arrays)

    def _held_input(self, msg, topic: str, name: str, convert) -> None:
        """An estimate; a rejected one is replaced by the last valid one."""
        k = self._tick(msg.header.stamp, topic)
        if k is None:
            return
        try:
            value = convert(msg, topic)
        except MessageError:
            if name in self.last_valid:
                self.buf.put(k, name, self.last_valid[name])
                self._arrived(k)
            raise
        self.buf.put(k, name, value)
        self._arrived(k)

    def _hold(self, k: int, topic: str) -> None:
        """The measurements of tick k were rejected: in lockstep, answer with the held command."""
        if not self.sync.holds_on_reject or self.exit_code is not None:
            return
        self.touch()
        if self.last_tau is None:
            self.log_once('hold-none', f'tick {k}: {topic} rejected before any valid tick; '
                                       'no command to hold, none sent')
            return
        if self.held_run >= self.hold_ticks:
            self.log_once('hold-limit', f'tick {k}: more than hold_limit '
                                        f'({self.hold_ticks} ticks) of held commands; sending '
                                        'none until valid measurements come')
            return
        self.held_run += 1
        self.held_total += 1
        self.log_once('hold', f'tick {k}: {topic} rejected; holding the last command '
                              f'{[round(float(x), 4) for x in self.last_tau]} N m '
                              '(logged once; the count is in the final "held" line)')
        cmd = joint_state_msg(tick_stamp(k, self.dt_ns), JOINT_NAMES, effort=self.last_tau)
        self.last_k = k
        self.buf.drop_through(k)
        self.last_out = ((self.pub_cmd, cmd),)
        self.pub_cmd.publish(cmd)

    # ------------------------------------------------------------------ one tick
    def _arrived(self, k: int) -> None:
        self.touch()
        self._process()

    def _process(self) -> None:
        """Compute what the tick synchronisation says is next (lockstep: every tick in order
        once all its inputs are in; real time: the newest tick whose measurements are in,
        with the newest estimate held: a late observer delays nothing)."""
        if self.exit_code is not None or self.plan is None or not self.core_ready:
            return
        while True:
            nxt = self.sync.next(self.buf, self.last_k, held=self.held_inputs)
            if nxt is None:
                return
            k, inputs = nxt
            if self.last_k < 0 and k > 0:
                self.get_logger().warning(f'joined the run at tick {k}')
            self._compute(k, inputs)

    def _compute(self, k: int, inp: dict) -> None:
        q, qd, stamp = inp['q']
        r = self.plan.row(k)
        if self.world:
            X, Xd, Xdd = base_motion.to_body(r['X_d'], r['Xd_d'], r['Xdd_d'], self.pose(k, inp['odom']),
                                             self.mount3)
            ref = self.Reference(X, Xd, Xdd, r['q_d'])
        else:
            ref = self.Reference(r['X_d'], r['Xd_d'], r['Xdd_d'], r['q_d'])
        phi_in = inp.get('phi_hat')
        tau = self.ctrl.step(q, qd, inp['F_e'], ref, phi_hat=phi_in)
        if not np.all(np.isfinite(tau)):
            self.fail(1, f'tick {k}: the {self.algorithm} command is not finite ({tau.tolist()}); '
                         'its state diverged. Not sent.')
            return
        # the command first: it is what the plant waits for
        sent = self._send_command(stamp, tau)
        self.last_k = k
        self.last_tau = tau
        if phi_in is not None:
            self.last_valid['phi_hat'] = phi_in
        if self.world:
            self.last_valid['odom'] = inp['odom']
        self.held_run = 0
        if not self.wanted(self.pub_state):
            self.last_out = sent
            return
        info = self.ctrl.info
        zeros = np.zeros(2)
        # what simulate() records as phi_hat: the observer's estimate for FONTSM-DOB
        phi_hat = phi_in if self.uses_observer else info.get('phi_hat', zeros)
        values = {
            'k': k, 't': k * self.dt, 'X_d': ref.X_d, 'X_r': info['X_r'], 'u': info['u'],
            's': info.get('s', zeros), 'phi_hat': phi_hat, 'w_hat': info.get('w_hat', zeros),
            'q_d': ref.q_d, 'tau': tau}
        state = self.publish_packed(self.pub_state, self._cdr_state.pack, self._state_msg, values)
        self.last_out = sent + ((self.pub_state, state),)

    def _state_msg(self, values) -> Float64MultiArray:
        return labelled_msg(self.algorithm, CONTROLLER_STATE_FIELDS, values)

    def _send_command(self, stamp, tau) -> tuple:
        """Publish the command of the tick stamped ``stamp``; return the (publisher,
        message) pairs sent. Native: /effort_command. ros2_control: the robot's command
        array first, then the same command stamped on /effort_command while anyone
        subscribes (the observer, the recorder: the array has no tick)."""
        if self.pub_robot is None:
            cmd = self.publish_packed(self.pub_cmd, self._cdr_cmd.pack, _command_msg, stamp, tau)
            return ((self.pub_cmd, cmd),)
        robot = self.io.command_msg(tau)
        self.pub_robot.publish(robot)
        if not self.wanted(self.pub_cmd):
            return ((self.pub_robot, robot),)
        cmd = self.publish_packed(self.pub_cmd, self._cdr_cmd.pack, _command_msg, stamp, tau)
        return ((self.pub_robot, robot), (self.pub_cmd, cmd))

    def interrupted(self) -> bool:
        told = super().interrupted()
        self._report_held()
        return told

    def finish(self, message: str = 'run complete') -> None:
        if self.exit_code is None:
            self._report_held()
        super().finish(message)

    def _report_held(self) -> None:
        if self.held_total:
            self.get_logger().warning(f'held {self.held_total} commands (ticks whose '
                                      'measurements were rejected)')

    def awaiting(self) -> str:
        k = self.last_k + 1
        missing = self.buf.missing(k) + (['ref'] if self.plan is None else [])
        what = ', '.join(self.sources[m] for m in missing) if missing else 'the inputs'
        return f'{what} for tick {k}'


def _command_msg(stamp, tau):
    """/effort_command's message object: the tick's joint torques."""
    return joint_state_msg(stamp, JOINT_NAMES, effort=tau)


def main(argv=None) -> int:
    return run_main('controller', __doc__.splitlines()[0], lambda: [ControllerNode()], argv)


if __name__ == '__main__':
    sys.exit(main())
