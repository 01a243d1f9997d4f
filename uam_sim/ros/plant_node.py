"""Plant node: the simulated cable-driven arm on the hovering quadrotor (:class:`uam_sim.plant.Plant`).

The plant is the clock of a run. Once it is ready (with ``wait_for_recorder`` or
``wait_for_nodes``: the recorder subscribes to its topics and every node of
``wait_for_nodes`` said ``ready``, see ``uam_control.ros.common``, "Recording"; else at
once) it publishes tick k (the measurements the loop waits for first, /joint_states and
/contact_wrench, then ``/clock`` and the others, all stamped ``t_k = k dt``), then

* ``mode: lockstep`` (default): waits for the ``/effort_command`` stamped k, applies it
  over one period and publishes tick k+1. Deterministic: the same numbers as the
  in-process :func:`uam_sim.simulate.simulate`. While it waits it re-publishes tick k every
  ``resend_period`` s (start-up discovery race); after ``lockstep_timeout`` s it ends the
  run with exit code 3 naming the missing command.
* ``mode: realtime``: after the same handshake on tick 0, steps every dt of wall-clock
  (monotonic) time with the newest command (zero-order hold). Over ticks 1..N-1 it counts
  commands on time (stamped with the tick being stepped), missing (an older command held),
  late (arrived after their tick was stepped) and overruns (a period that started more
  than one period late; the schedule then restarts from now, no catch-up burst). The
  periods are run by the spin loop (``RunNode.deadline``), not by an rclpy timer, whose
  back-to-back firing after an overrun starves the subscriptions. No command at all for
  ``lockstep_timeout`` s ends the run.

Bad commands and the command watchdog
-------------------------------------
A command that cannot be used (NaN or Inf, wrong length, other joint names, a stamp off
the tick grid, of a tick not yet published, or of a tick before the one awaited that was
never answered) is rejected and logged once per kind (common.py, "Bad messages"); it is
never applied. In lockstep the plant keeps waiting for a valid command of its tick (and
ends the run after ``lockstep_timeout``). In real time it holds the last valid command
(zero-order hold) for up to ``command_watchdog`` s (default 0.05); when the newest valid
command is for a tick older than that (counted in ticks: a stalled process does not make a
fresh command stale), it applies the *safe torque* of :mod:`uam_sim.safety`,
``G(q) + K_s (q_hold - q) - D_s thetadot`` (gravity compensation, a hold of the posture
where the watchdog expired, motor damping), until a valid command comes again. Both
transitions are logged; the ticks under the safe torque are counted (``safe_ticks``) and
flagged in the log (``safe_torque``, and ``cmd_tick`` -1).

After the last tick (``duration``) it writes the log ``log_npz`` (if set), publishes
``done`` on ``/run_status`` and exits 0; its end record (``end_record``) carries the run's
figures (``run``: the log's meta without the configuration).

The log (:func:`uam_control.ros.common.save_run_log`, read back by ``load_run_log`` as a
SimResult): per tick k, the plant's own signals (X, Xdot, F_e, q, qdot, theta, disturbance,
base_accel; tau = the command applied at tick k, tau_applied after the saturation) and the
controller's /controller_state of tick k (Xd, Xr, u, s, phi_hat, q_ref, w_hat,
tau_controller); extras cmd_tick (tick of the command applied; -1: the safe torque), thetad, safe_torque, cmd_latency (s, state k
sent -> command k received), wall (s), controller_state_received; ``meta`` (JSON): case,
controller, dt, seed, torque_limit, mode, engine, ticks, speed, wall_time, sim_time, the real-time
counts, within_1ms, latency_p50/p99 and the plant's whole configuration. In real time a
tick the controller skipped holds the previous controller state.

Publishes
---------
/clock (rosgraph_msgs/Clock, STREAM)
    t_k, after /joint_states and /contact_wrench of tick k (while anyone subscribes).
/joint_states (sensor_msgs/JointState, STREAM)
    joint_1..3: position q (rad), velocity qdot (rad/s), effort = motor torque applied
    over the period that ended at t_k (N m, after the saturation).
/motor_states (sensor_msgs/JointState, STREAM)
    motor_1..3: position theta, velocity thetadot (motor side of the cables, rad, rad/s).
/contact_wrench (geometry_msgs/WrenchStamped, STREAM, frame body)
    force.x, force.z: F_e, the force of the gripper on the target (N; wrist sensor).
/ee_accel (geometry_msgs/AccelStamped, STREAM, frame body)
    linear.x, .z: gripper acceleration Xdd (m/s^2), for the paper-form observer.
/disturbance (geometry_msgs/WrenchStamped, STREAM, frame body)
    force.x, .z: the injected disturbance force at the gripper (N), ground truth.
/base_accel (geometry_msgs/AccelStamped, STREAM, frame body)
    linear.x, .z: the injected hover acceleration of the quadrotor (m/s^2), ground truth.
/plant_status (std_msgs/Float64MultiArray, transient_local, keep_last 100)
    every 100 ticks and at the end; columns k, t, duration, ticks, on_time, late, missing,
    resent, wall, realtime, startup_resent, overruns (see common.PLANT_STATUS_FIELDS).
/run_status (std_msgs/String, STATUS)
    ``done`` at the end, ``failed plant: <reason>`` on a failure.

Subscribes
----------
/effort_command (sensor_msgs/JointState, STREAM): joint_1..3 effort = motor torque command
    (N m) for the period starting at its stamp.
/controller_state (std_msgs/Float64MultiArray, STREAM): logged (X_d, X_r, u, s, phi_hat ...);
    subscribed only with ``log_npz`` (nothing else reads it here).
/run_status (std_msgs/String, STATUS).

The ros2_control interface (``interface:=ros2_control``, real time only)
--------------------------------------------------------------------------
The plant speaks the conventions of a ros2_control robot (:mod:`uam_control.ros.ros2_control`):
``joint_states_topic`` carries ``joints`` (q, qdot, applied torque) and ``motor_joints``
(theta, thetadot, the same torque) by name, instead of /joint_states and /motor_states;
F_e goes to ``wrench_topic`` (frame body) instead of /contact_wrench; commands come as
std_msgs/Float64MultiArray on ``command_topic`` in ``command_joints`` order, without a stamp:
each is taken as the command of the tick published last (see ``_on_robot_command``: the
on-time count then means a new command during the period, ``late`` stays 0, and the
latencies of the log are approximate; the recording's stamped /effort_command has the exact
ones). The other topics are unchanged. Its parameters: interface (native | ros2_control),
joints, command_joints, motor_joints, joint_states_topic, wrench_topic, command_topic
(docs/parameters.md, "The topic interface").

Parameters
----------
case, case1.*, case2.*, hover.*, arm.*, transmission.*, target.*, disturbance.*, simulation.*,
sensing.*, actuation.*, model_error.*, vehicle.*, flight_controller.*, wind.*
    The Config sections of the plant (config/uam.yaml; ``profile`` picks the shipped
    defaults, see :func:`uam_control.ros.common.declare_config`).
duration (double, s, default 0 = the case's duration)
mode (string, lockstep | realtime), lockstep_timeout (double, s, 5), startup_timeout (30)
resend_period (double, s, 0.25): lockstep re-publication of a tick still unanswered.
command_watchdog (double, s, 0.05): real time: the safe torque after this long without a
    valid command (above).
wait_for_recorder (bool, false), recorder_node (string, recorder), ready_settle (s, 0.5):
    see common.py, "Recording".
wait_for_nodes (string, comma-separated, default ''): nodes whose ``ready`` the plant
    awaits before tick 0 (``uam-case``: planner, observer, controller).
log_npz (string, default ''): where to write the run log (see common.save_run_log).
engine (string, builtin | mujoco | uam, default builtin): the dynamics of the
    :class:`uam_sim.plant.Plant`, its built-in equations or MuJoCo's
    (:class:`uam_sim.mujoco_engine.MujocoEngine`; the same world, sensors, actuators, topics
    and log; the ``engine`` is in the log's meta and the end record), or the whole aircraft
    in MuJoCo (:class:`uam_sim.uam_engine.UamEngine`: the arm's topics as before, plus the
    vehicle's /odometry (nav_msgs/Odometry: pose in ``world``, W of uam_engine, NED-like;
    twist in ``base_link``, FRD) and /imu (sensor_msgs/Imu in ``base_link``: body rates and
    the specific force R^T (a - g)), every tick while anyone subscribes, with the noise of
    ``sensing.odometry_*`` and ``sensing.imu_*`` (:class:`uam_sim.realism.VehicleSensors`).
    The vehicle, its autopilot and the wind are configured by ``vehicle.*``,
    ``flight_controller.*`` and ``wind.*``.
status_every (int, ticks, 100): period of /plant_status.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from geometry_msgs.msg import AccelStamped, WrenchStamped
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from uam_control.config import ConfigError, n_ticks, to_dict
from uam_control.ros.common import (CONTROLLER_STATE_FIELDS, EXIT_ERROR, JOINT_NAMES,
                                    MOTOR_NAMES, NODE_SECTIONS, PLANT_STATUS_FIELDS,
                                    QOS_PLANT_STATUS, QOS_STREAM, STATUS_DONE, TOPICS,
                                    MessageError, RunNode, accel_msg, declare, declare_config,
                                    dt_nanoseconds,
                                    joint_state_arrays, joint_state_msg, labelled_arrays,
                                    labelled_msg, run_main, save_run_log, stamp_tick, tick_stamp,
                                    wrench_msg)
from uam_control.ros.cdr_pack import AccelCdr, ClockCdr, JointStateCdr, VehicleCdr, WrenchCdr
from uam_control.ros.messages import vehicle_msgs
from uam_control.ros.ros2_control import declare_interface
from uam_sim import ENGINES
from uam_sim.safety import safe_torque

#: SimResult fields the plant fills from its own state and from /controller_state.
_STATE_FIELDS = {'X': 2, 'Xdot': 2, 'F_e': 2, 'q': 3, 'qdot': 3, 'theta': 3, 'disturbance': 2,
                 'base_accel': 2, 'tau': 3, 'tau_applied': 3, 'q_meas': 3, 'qdot_meas': 3,
                 'F_e_meas': 2}
_CTRL_FIELDS = {'Xd': ('X_d', 2), 'Xr': ('X_r', 2), 'u': ('u', 2), 's': ('s', 2),
                'phi_hat': ('phi_hat', 2), 'q_ref': ('q_d', 3), 'w_hat': ('w_hat', 2),
                'tau_controller': ('tau', 3)}


def clock_msg(stamp) -> ClockMsg:
    clock = ClockMsg()
    clock.clock = stamp
    return clock


def arm_state_msg(stamp, q, qd, tau) -> JointState:
    return joint_state_msg(stamp, JOINT_NAMES, q, qd, tau)


def motor_state_msg(stamp, theta, thetad) -> JointState:
    return joint_state_msg(stamp, MOTOR_NAMES, theta, thetad)


class PlantNode(RunNode):
    def __init__(self, **kwargs):
        super().__init__('plant', **kwargs)
        cfg = declare_config(self, NODE_SECTIONS['plant'])
        duration = declare(self, 'duration', 0.0, 'simulated time of the run (s); 0: the case duration')
        self.log_npz = declare(self, 'log_npz', '', 'file for the run log (.npz); empty: none')
        self.resend_period = float(declare(self, 'resend_period', 0.25,
                                           'lockstep: re-publish an unanswered tick after this many s'))
        self.status_every = int(declare(self, 'status_every', 100, 'ticks between /plant_status'))
        watchdog = declare(self, 'command_watchdog', 0.05,
                           'real time: safe torque after this long without a valid command (s)')
        if isinstance(watchdog, bool) or not isinstance(watchdog, (int, float)) or \
                not watchdog > 0:
            raise ConfigError(f'command_watchdog = {watchdog!r}: must be a number > 0 (s)')
        self.watchdog = float(watchdog)
        peers = declare(self, 'wait_for_nodes', '',
                        "nodes (comma-separated) whose 'ready' the plant awaits before tick 0")
        if isinstance(peers, str):
            peers = peers.split(',')
        if not isinstance(peers, list) or not all(isinstance(x, str) for x in peers):
            raise ConfigError(f'wait_for_nodes = {peers!r}: must be node names, comma-separated')
        self.wait_for_nodes = [x.strip() for x in peers if x.strip()]
        engine = declare(self, 'engine', 'builtin', 'dynamics of the plant: builtin | mujoco | uam')
        if engine not in ENGINES:
            raise ConfigError(f'engine = {engine!r}: must be one of {", ".join(ENGINES)}')
        if isinstance(duration, bool) or not isinstance(duration, (int, float)) or duration < 0:
            raise ConfigError(f'duration = {duration!r}: must be a number >= 0 (s)')
        if self.status_every < 1 or self.resend_period <= 0:
            raise ConfigError('status_every must be >= 1 and resend_period > 0')

        self.cfg = cfg
        self.case = cfg.case
        self.dt = cfg.simulation.dt
        self.dt_ns = dt_nanoseconds(self.dt)
        self.N = n_ticks(cfg, self.case, float(duration) or None)
        self.watchdog_ticks = max(1, int(round(self.watchdog / self.dt)))
        self.engine = engine
        #: the plant (its kernels; the hovering arm or the aircraft), built beside discovery
        #: (:meth:`build_core`, below), and the torque that held the arm at rest before t = 0:
        #: the command until the first arrives
        self.plant = self.hold = None

        q = self.qos
        #: the topic interface (uam_control.ros.ros2_control): native or ros2_control
        self.io = io = declare_interface(self, 'plant')
        self.pub_clock = self.create_publisher(ClockMsg, TOPICS['clock'], q)
        self.pub_joints = self.create_publisher(JointState, io.joint_states_topic, q)
        # (ros2_control: the motors are joints of /joint_states)
        self.pub_motors = None if io.ros2_control else \
            self.create_publisher(JointState, TOPICS['motor_states'], q)
        self.pub_wrench = self.create_publisher(WrenchStamped, io.wrench_topic, q)
        self.pub_accel = self.create_publisher(AccelStamped, TOPICS['ee_accel'], q)
        self.pub_dist = self.create_publisher(WrenchStamped, TOPICS['disturbance'], q)
        self.pub_base = self.create_publisher(AccelStamped, TOPICS['base_accel'], q)
        # the truth, where the sensors are not exact (else /joint_states is the truth)
        self.exact_sensors = cfg.sensing.exact
        if not self.exact_sensors:
            self.pub_true_joints = self.create_publisher(JointState, TOPICS['true_joint_states'], q)
            self.pub_true_motors = self.create_publisher(JointState, TOPICS['true_motor_states'], q)
            self.pub_true_wrench = self.create_publisher(WrenchStamped, TOPICS['true_contact_wrench'], q)
        #: the coupled aircraft (engine uam): the vehicle's odometry and IMU, as a real vehicle
        #: reports them (uam_sim.uam_engine.UamEngine.vehicle_state, .imu)
        self.vehicle = None      # (the engine, once built)
        if engine == 'uam':
            from nav_msgs.msg import Odometry
            from sensor_msgs.msg import Imu
            self.pub_odom = self.create_publisher(Odometry, TOPICS['odometry'], q)
            self.pub_imu = self.create_publisher(Imu, TOPICS['imu'], q)
        self.pub_status = self.create_publisher(Float64MultiArray, TOPICS['plant_status'],
                                                QOS_PLANT_STATUS)
        #: the per-tick messages packed to their serialized bytes, for the topics no node of
        #: this process takes in-process (RunNode.raw_ok): a few us against tens for a
        #: message object (uam_control.ros.cdr_pack)
        self._cdr_clock, self._cdr_wrench, self._cdr_accel = ClockCdr(), WrenchCdr(), AccelCdr()
        self._cdr_motors = JointStateCdr(MOTOR_NAMES, ('position', 'velocity'))
        self._cdr_joints = JointStateCdr(JOINT_NAMES)
        self._cdr_vehicle = VehicleCdr() if engine == 'uam' else None
        if io.ros2_control:
            self.subscribe(Float64MultiArray, io.command_topic, self._on_robot_command, q)
        else:
            self.subscribe(JointState, TOPICS['effort_command'], self._on_command, q)
        #: whether the log takes the controller's state (only a log needs it: no delivery
        #: per tick otherwise)
        self.logs_ctrl_state = bool(self.log_npz)
        if self.logs_ctrl_state:
            self.subscribe(Float64MultiArray, TOPICS['controller_state'], self._on_ctrl_state,
                           QOS_STREAM)

        N = self.N
        self.log = {name: np.full((N, n), np.nan) for name, n in _STATE_FIELDS.items()}
        self.log.update({name: np.full((N, n), np.nan) for name, (_, n) in _CTRL_FIELDS.items()})
        self.log['cmd_tick'] = np.full(N, -1, dtype=np.int64)      # tick of the command applied
        self.log['cmd_latency'] = np.full(N, np.nan)               # s, state k sent -> command k in
        self.log['wall'] = np.full(N, np.nan)                      # s since tick 0 was sent
        self.log['safe_torque'] = np.zeros(N, dtype=bool)          # watchdog: safe torque applied
        self.log['thetad'] = np.full((N, 3), np.nan)               # motor velocities (rad/s)
        self.t_pub = np.full(N, np.nan)
        self.ctrl_rows = np.zeros(N, dtype=bool)   # /controller_state received for tick k
        self.cmd_seen = np.zeros(N, dtype=bool)    # /effort_command received for tick k
        self.algorithm = ''

        self.k = 0
        # waiting (for its core, the recorder and the peers) -> starting (tick 0 out,
        # unanswered) -> running -> draining -> ended
        self.phase = 'waiting'
        self.latest = None             # realtime: (tick, tau) of the newest command
        self.counts = {'on_time': 0, 'late': 0, 'missing': 0, 'resent': 0, 'startup_resent': 0,
                       'overruns': 0, 'safe_ticks': 0}
        self.q_hold = None             # realtime: the posture held under the safe torque
        self.t0_wall = None
        self.t_sent = 0.0
        self.t_drain = 0.0
        self.t_run = None              # wall clock when tick 0 was answered
        self.t_end = None
        self.t_next = None
        self._m = self._stamp = None
        self.get_logger().info(
            f'{self.case}, {self.N} ticks of {self.dt * 1e3:g} ms ({(self.N - 1) * self.dt:g} s), '
            f'mode {self.run["mode"]}, log {self.log_npz or "(none)"}'
            + (f', waiting for {", ".join(self.wait_for_nodes)}' if self.wait_for_nodes else '')
            + (' and the recorder' if self.run['wait_for_recorder'] else ''))
        waits = bool(self.run['wait_for_recorder'] or self.wait_for_nodes)
        self.waiting_for = 'the peers and the recorder to be ready' if waits else \
            'its core (the kernels) to load'

        def build():
            from uam_control.trajectory import case_plan
            from uam_sim.plant import make_plant
            q0 = case_plan(cfg, self.case).q_start
            # the coupled engine without its vehicle record: nothing here reads it, and a run
            # of hours would hold it whole (the vehicle goes out on /odometry and /imu)
            plant = make_plant(cfg, q0, engine, **({'record': False} if engine == 'uam' else {}))
            self.hold = plant.arm.gravity(q0)
            self.latest = (-1, self.hold)
            self.vehicle = plant.dynamics if engine == 'uam' else None
            self.plant = plant

        def start():
            if not waits and self.phase == 'waiting' and self.exit_code is None:
                self.phase = 'starting'
                self._publish_tick()   # (nobody to wait for: tick 0 at once)
        self.build_core(build, start)

    # ------------------------------------------------------------------ start-up
    def peers_missing(self) -> list[str]:
        return [n for n in self.wait_for_nodes if n not in self.ready_peers]

    def on_ready(self) -> None:
        if self.phase == 'waiting' and self.exit_code is None:
            self.phase = 'starting'
            self.get_logger().info('publishing tick 0')
            self._publish_tick()

    # ------------------------------------------------------------------ publishing
    def _publish_tick(self) -> None:
        """Measure tick self.k, publish it (the loop's measurements first) and log it."""
        k = self.k
        m = self.plant.measure()
        stamp = tick_stamp(k, self.dt_ns)
        self._m, self._stamp = m, stamp
        self.sim_k = k
        now = time.perf_counter()
        if self.t0_wall is None:
            self.t0_wall = now
        self.t_pub[k] = now
        self._send()       # (first: the log can wait, the loop cannot)
        row = self.log
        # the run log holds the truth, as simulate() records it, and what the sensors said
        row['X'][k], row['Xdot'][k], row['F_e'][k] = m['X'], m['Xd'], m['F_e_true']
        row['q'][k], row['qdot'][k], row['theta'][k] = m['q_true'], m['qd_true'], m['theta_true']
        row['thetad'][k] = m['thetad_true']
        row['q_meas'][k], row['qdot_meas'][k], row['F_e_meas'][k] = m['q'], m['qd'], m['F_e']
        row['disturbance'][k], row['base_accel'][k] = m['disturbance'][:2], m['disturbance'][2:]
        row['wall'][k] = now - self.t0_wall
        if k % self.status_every == 0:
            self._publish_status()

    def _send(self) -> None:
        """Publish the current tick: /joint_states and /contact_wrench (what the loop waits
        for) first, always; /clock and the other measurements and the ground truth only while
        someone subscribes (a count costs 3 us, a message 20-40 us). A topic that no node of
        this process takes in-process goes out as its serialized bytes (RunNode.raw_ok)."""
        m, stamp, send = self._m, self._stamp, self.publish_packed
        io, tau = self.io, self.plant.tau_applied
        send(self.pub_joints, io.plant_joint_state_bytes, io.plant_joint_state, stamp, m, tau)
        send(self.pub_wrench, self._cdr_wrench.pack, wrench_msg, stamp, m['F_e'])
        if self.wanted(self.pub_clock):
            send(self.pub_clock, self._cdr_clock.pack, clock_msg, stamp)
        if self.wanted(self.pub_accel):
            send(self.pub_accel, self._cdr_accel.pack, accel_msg, stamp, m['Xdd'])
        if self.pub_motors is not None and self.wanted(self.pub_motors):
            send(self.pub_motors, self._cdr_motors.pack, motor_state_msg, stamp, m['theta'],
                 m['thetad'])
        if self.wanted(self.pub_dist):
            send(self.pub_dist, self._cdr_wrench.pack, wrench_msg, stamp, m['disturbance'][:2])
        if self.wanted(self.pub_base):
            send(self.pub_base, self._cdr_accel.pack, accel_msg, stamp, m['disturbance'][2:])
        if self.vehicle is not None and (self.wanted(self.pub_odom) or self.wanted(self.pub_imu)):
            odo_arrays, (gyro, force) = self.plant.vehicle_measure()
            if self.raw_ok(self.pub_odom) and self.raw_ok(self.pub_imu):
                odo, imu = self._cdr_vehicle.pack(stamp, odo_arrays, gyro, force)
            else:
                odo, imu = vehicle_msgs(stamp, odo_arrays, gyro, force)
            if self.wanted(self.pub_odom):
                self.pub_odom.publish(odo)
            if self.wanted(self.pub_imu):
                self.pub_imu.publish(imu)
        if not self.exact_sensors:
            if self.wanted(self.pub_true_joints):
                send(self.pub_true_joints, self._cdr_joints.pack, arm_state_msg, stamp,
                     m['q_true'], m['qd_true'], tau)
            if self.wanted(self.pub_true_motors):
                send(self.pub_true_motors, self._cdr_motors.pack, motor_state_msg, stamp,
                     m['theta_true'], m['thetad_true'])
            if self.wanted(self.pub_true_wrench):
                send(self.pub_true_wrench, self._cdr_wrench.pack, wrench_msg, stamp, m['F_e_true'])
        self.t_sent = time.monotonic()

    def _publish_status(self) -> None:
        c = self.counts
        wall = 0.0 if self.t0_wall is None else time.perf_counter() - self.t0_wall
        self.pub_status.publish(labelled_msg('plant_status', PLANT_STATUS_FIELDS, {
            'k': self.k, 't': self.k * self.dt, 'duration': (self.N - 1) * self.dt,
            'ticks': self.k, 'on_time': c['on_time'], 'late': c['late'], 'missing': c['missing'],
            'resent': c['resent'], 'wall': wall, 'realtime': float(self.sync.paced),
            'startup_resent': c['startup_resent'], 'overruns': c['overruns']}))

    # ------------------------------------------------------------------ inputs
    def _on_command(self, msg: JointState) -> None:
        if self.phase in ('waiting', 'draining', 'ended'):
            return  # (waiting: tick 0 is not out; a command now is from someone else)
        topic = TOPICS['effort_command']
        kc = stamp_tick(msg.header.stamp, self.dt_ns, topic)
        tau = joint_state_arrays(msg, JOINT_NAMES, ('effort',), topic)['effort']
        if kc > self.k:
            raise MessageError(f'{topic}: command stamped tick {kc} while the plant is at tick '
                               f'{self.k} (a second controller or a stale run?)', 'stamp_future')
        if kc < 0 or (self.sync.older_is_fault and kc < self.k and not self.cmd_seen[kc]):
            raise MessageError(f'{topic}: command stamped tick {kc}, an earlier tick than the '
                               f'awaited {self.k} and never answered before (out of order)',
                               'stamp_stale')
        if kc < self.k and self.cmd_seen[kc] and not self.sync.paced and \
                not np.array_equal(tau, self.log['tau'][kc]):
            self.conflict(topic, f'two different commands for tick {kc}: '
                                 f'{self.log["tau"][kc].tolist()} applied, {tau.tolist()} now')
            return
        self.touch()
        self.cmd_seen[kc] = True
        if np.isnan(self.log['cmd_latency'][kc]):
            self.log['cmd_latency'][kc] = time.perf_counter() - self.t_pub[kc]
        if self.phase == 'starting':
            if kc != 0:
                return
            self.phase = 'running'
            self.t_run = time.perf_counter()
            self.get_logger().info(f'peers answered tick 0 after {self.counts["startup_resent"]} '
                                   're-sends; running')
            if self.sync.paced:
                self.latest = (kc, tau)
                self.t_next = time.monotonic() + self.dt
                return
        if self.sync.paced:
            if kc < self.k:
                self.counts['late'] += 1
            if kc > self.latest[0]:
                self.latest = (kc, tau)
            return
        if kc < self.k:
            return  # a re-sent command of a tick already applied
        self._step_to_next(tau, kc)

    def _on_robot_command(self, msg: Float64MultiArray) -> None:
        """ros2_control (real time only): a command array, which has no stamp. It is taken
        as the command of the tick published last: the newest command is applied (zero-order
        hold), as a ros2_control hardware loop applies what its effort controller holds.
        So a command is counted on time when it came during its period; one that came a
        period late counts as the next tick's, and ``late`` stays 0 (the recording's
        stamped /effort_command gives the exact latencies, see uam-analyze)."""
        if self.phase in ('waiting', 'draining', 'ended'):
            return
        tau = self.io.command_tau(msg, self.io.command_topic)
        kc = self.k
        self.touch()
        self.cmd_seen[kc] = True
        if np.isnan(self.log['cmd_latency'][kc]):
            self.log['cmd_latency'][kc] = time.perf_counter() - self.t_pub[kc]
        if self.phase == 'starting':
            self.phase = 'running'
            self.t_run = time.perf_counter()
            self.get_logger().info(f'peers answered tick 0 after {self.counts["startup_resent"]} '
                                   're-sends; running')
            self.t_next = time.monotonic() + self.dt
        self.latest = (kc, tau)

    def deadline(self) -> float | None:
        return self.t_next if self.sync.paced and self.phase == 'running' else None

    def on_deadline(self, now: float) -> None:
        """Real time: one period elapsed; step with the newest command (zero-order hold).

        The next period starts dt after this one was due; after an overrun of more than a
        period the schedule restarts from now (counted in ``overruns``), without a burst.
        """
        self.t_next += self.dt
        if self.t_next < now:
            self.counts['overruns'] += 1
            self.t_next = now + self.dt
        kc, tau = self.latest
        if self.k == 0:
            pass                      # tick 0 is the handshake: its command is always in
        elif kc == self.k:
            self.counts['on_time'] += 1
        else:
            self.counts['missing'] += 1
        # the age of the newest valid command in ticks (not in wall time since it came: a
        # process stalled between its arrival and this period must not count it stale)
        if self.k - kc > self.watchdog_ticks:
            tau, kc = self._safe_torque(self.k - kc), -1
        elif self.q_hold is not None:
            self.get_logger().warning(f'tick {self.k}: valid commands again after '
                                      f'{self.counts["safe_ticks"]} ticks of safe torque (in all)')
            self.q_hold = None
        self._step_to_next(tau, kc)

    def _safe_torque(self, age: int):
        """The command watchdog expired: :func:`uam_sim.safety.safe_torque` for this tick."""
        m = self._m
        if self.q_hold is None:
            self.q_hold = m['q'].copy()
            self.get_logger().warning(
                f'tick {self.k}: command watchdog: no valid command for {age} ticks '
                f'({1e3 * age * self.dt:g} ms > {1e3 * self.watchdog:g} ms); applying the '
                f'safe torque (gravity, hold of q = {np.round(self.q_hold, 4).tolist()} rad, motor '
                'damping) until one comes')
        self.counts['safe_ticks'] += 1
        self.log['safe_torque'][self.k] = True
        return safe_torque(self.plant.arm, m['q'], m['thetad'], self.q_hold)

    def _step_to_next(self, tau, kc: int) -> None:
        """Apply ``tau`` (the command of tick ``kc``), then publish the next tick or end the run."""
        self._apply(tau, kc)
        if self.k < self.N - 1:
            self.k += 1
            self._publish_tick()
        else:
            self._end()

    def _apply(self, tau, kc: int) -> None:
        """Log the command used at tick k and, unless k is the last tick, step the plant."""
        k = self.k
        self.log['tau'][k] = tau
        self.log['cmd_tick'][k] = kc
        if k < self.N - 1:
            self.plant.step(tau)
            self.log['tau_applied'][k] = self.plant.tau_applied
        else:  # as simulate(): the last command goes through the actuators, the state stays
            self.log['tau_applied'][k] = self.plant.actuate(tau)

    def _on_ctrl_state(self, msg: Float64MultiArray) -> None:
        label, v = labelled_arrays(msg, CONTROLLER_STATE_FIELDS, TOPICS['controller_state'])
        k = int(v['k'][0])
        if not 0 <= k < self.N or self.ctrl_rows[k]:
            return
        self.algorithm = label
        for name, (src, _) in _CTRL_FIELDS.items():
            self.log[name][k] = v[src]
        self.ctrl_rows[k] = True

    # ------------------------------------------------------------------ time limits, end
    def awaiting(self) -> str:
        if self.phase == 'waiting' and not self.core_ready:
            return 'its core (the kernels) to load'
        if self.phase == 'waiting':
            return ', '.join((['the recorder'] if self.run['wait_for_recorder'] else [])
                             + self.wait_for_nodes) + ' (to start tick 0)'
        k = self.k
        what = 'any /effort_command' if self.sync.paced and self.phase == 'running' else \
            f'/effort_command stamped tick {k} (t = {k * self.dt:.3f} s)'
        return f'{what} from the controller (are planner, observer and controller running?)'

    def check(self, now: float) -> None:
        if self.exit_code is not None:
            return
        if self.phase == 'draining':
            # the controller sends its state after its command: wait for the state of every
            # command that came (all ticks in lockstep), briefly
            if not self.logs_ctrl_state or self.ctrl_rows[self.cmd_seen].all() or \
                    now - self.t_drain > min(1.0, self.run['lockstep_timeout']):
                self._write_and_finish()
            return
        if self.phase == 'starting' or (self.phase == 'running' and self.sync.resends):
            if now - self.t_sent >= self.resend_period:
                self._send()
                self.counts['startup_resent' if self.phase == 'starting' else 'resent'] += 1
        super().check(now)

    def _end(self) -> None:
        self.phase = 'draining'
        self.t_end = time.perf_counter()
        self.t_drain = time.monotonic()
        self.k = self.N - 1
        self._publish_status()
        self.check(self.t_drain)

    def _write_and_finish(self) -> None:
        self.phase = 'ended'
        missing = int((~self.ctrl_rows).sum())
        if missing and not self.sync.paced and self.logs_ctrl_state:
            self.get_logger().warning(f'{missing} ticks without /controller_state in the log '
                                      '(filled with the previous state)')
        self._fill_controller_state()
        # wall time of ticks 1..N-1 (after the start-up handshake on tick 0)
        wall = float(self.t_end - self.t_run) if self.t_run is not None else 0.0
        lat = self.log['cmd_latency']
        meta = self.meta(wall, lat)
        self.summary = {k: v for k, v in meta.items() if k != 'config'}
        if self.log_npz:
            try:
                save_run_log(self.log_npz, self.log, meta)
            except OSError as exc:
                self.fail(EXIT_ERROR, f'cannot write log_npz {self.log_npz!r}: {exc}')
                return
        self.get_logger().info(
            f'{self.N} ticks, {meta["sim_time"]:.3f} s simulated in {wall:.2f} s wall '
            f'({meta["speed"]:.3f} x real time)'
            + (f'; on time {self.counts["on_time"]}, missing {self.counts["missing"]}, late '
               f'{self.counts["late"]}, command within 1 ms {100 * meta["within_1ms"]:.1f} %'
               if self.sync.paced else '')
            + (f'; wrote {self.log_npz}' if self.log_npz else ''))
        self.status_pub.publish(String(data=STATUS_DONE))
        self.flush_status(2.0)
        self.finish()

    def _fill_controller_state(self) -> None:
        """Rows of ticks the controller did not compute (real time skips ticks) hold the
        previous state (what was in effect), the first rows the first state; the mask of
        received rows is logged as ``controller_state_received``."""
        got = self.ctrl_rows
        self.log['controller_state_received'] = got.copy()
        if got.all() or not got.any():
            return
        idx = np.where(got, np.arange(self.N), -1)
        idx = np.maximum.accumulate(idx)
        idx[idx < 0] = np.argmax(got)
        for name in _CTRL_FIELDS:
            self.log[name] = self.log[name][idx]

    def meta(self, wall: float, lat: np.ndarray) -> dict:
        sim = (self.N - 1) * self.dt   # simulated in ``wall`` (tick 0 is the handshake)
        got = lat[np.isfinite(lat)]
        return {
            'case': self.case, 'controller': self.algorithm, 'dt': self.dt,
            'seed': self.cfg.disturbance.seed, 'torque_limit': list(self.cfg.transmission.torque_limit),
            'wall_time': wall, 'sim_time': sim, 'speed': sim / wall if wall > 0 else float('inf'),
            'mode': self.run['mode'], 'engine': self.engine, 'ticks': self.N, **self.counts,
            'controller_state_missing': int((~self.ctrl_rows).sum()),
            'rejected': dict(self.rejected),
            'commands_received': int(got.size),
            'within_1ms': float(np.mean(np.isfinite(lat[1:]) & (lat[1:] <= 1e-3))) if self.N > 1 else 1.0,
            'latency_p50': float(np.median(got)) if got.size else float('nan'),
            'latency_p99': float(np.percentile(got, 99)) if got.size else float('nan'),
            'config': to_dict(self.cfg),
        }

    def end_info(self) -> dict:
        """The end record's ``run``: the log's meta without the configuration (speed,
        wall and sim time, the real-time counts, within_1ms, latency p50/p99 ...)."""
        return {'run': getattr(self, 'summary', None)}

    def interrupted(self) -> bool:
        if self.exit_code is not None or self.phase == 'ended':
            return False
        self.get_logger().warning(f'interrupted at tick {self.k} of {self.N}; no log written')
        return super().interrupted()

    def on_run_interrupted(self) -> None:
        self.get_logger().warning(f'interrupted at tick {self.k} of {self.N} (with the run); '
                                  'no log written')


def main(argv=None) -> int:
    return run_main('plant', __doc__.splitlines()[0], lambda: [PlantNode()], argv)


if __name__ == '__main__':
    sys.exit(main())
