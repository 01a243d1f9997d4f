"""Planner node: the reference trajectory of the case (:func:`uam_control.trajectory.case_plan`).

At start it computes the plan on the tick grid of the run (``CartesianPlan.sample_grid``
over ``duration``, the grid :func:`uam_sim.simulate.simulate` uses; past the plan's own
duration, where the plan is held at the goal, one held point stands for the rest) and
latches it on ``/plan``: the controller takes the reference of each tick from it, so the
planner is off the critical path of a tick. For recording and outside tools, each ``/clock`` t_k from the
plant is answered with ``/reference`` stamped t_k while anyone subscribes to it
(message-driven: under sim time a timer would fire once per clock jump, not once per
period). Beyond the grid (a plant told a longer duration) it samples the plan, once only
past the plan's motion (``CartesianPlan.still_after``: held at the goal).

Publishes
---------
/reference (trajectory_msgs/JointTrajectory, STREAM, stamp t_k, frame body)
    One point over joint_names joint_1, joint_2, joint_3, gripper_x, gripper_z:
    positions [q_d (rad), X_d (m)], velocities [qd_d, Xd_d], accelerations [qdd_d, Xdd_d].
    time_from_start = 0.
/plan (trajectory_msgs/JointTrajectory, LATCHED, stamp 0)
    The same layout, one point per tick k = 0..duration/dt of the run, time_from_start = k dt.
/run_status (std_msgs/String, STATUS): only ``failed planner: <reason>``.

Subscribes
----------
/clock (rosgraph_msgs/Clock, STREAM; in a recorded run (``wait_for_recorder``) and composed
    always, otherwise only while /reference has a subscriber: else the planner only serves
    the latched plan and waits for the end of the run),
/run_status (std_msgs/String, STATUS).
A /clock between two ticks, older than the last one answered, or far ahead of it is
rejected (common.py, "Bad messages"): no /reference is sent for it.

Parameters
----------
case, case1.*, case2.*, hover.*, arm.*, simulation.* (Config sections; ``profile`` picks the
shipped defaults). duration (double, s, default 0 = the case's duration): the run's, as the
plant's. mode, lockstep_timeout, startup_timeout (see common.py).
"""
from __future__ import annotations

import sys

import numpy as np
from rosgraph_msgs.msg import Clock as ClockMsg
from trajectory_msgs.msg import JointTrajectory

from uam_control.config import ConfigError, n_ticks
from uam_control.ros.common import (NODE_SECTIONS, QOS_LATCHED, TOPICS, RunNode,
                                    check_order, declare, declare_config, dt_nanoseconds,
                                    reference_msg, run_main, stamp_tick, tick_stamp)
from uam_control.ros.cdr_pack import ReferenceCdr
from uam_control.ros.messages import MessageError, plan_msg
from uam_control.ros.node import GRAPH_SCAN_PERIOD


#: The nodes of the run whose leaving ends a planner that only serves /plan (``_watch_peers``).
PEERS = frozenset({'plant', 'observer', 'controller'})


class PlannerNode(RunNode):
    def __init__(self, **kwargs):
        super().__init__('planner', **kwargs)
        cfg = declare_config(self, NODE_SECTIONS['planner'])
        self.dt = cfg.simulation.dt
        self.dt_ns = dt_nanoseconds(self.dt)
        duration = declare(self, 'duration', 0.0, 'simulated time of the run (s); 0: the case '
                           'duration (the plan covers the run)')
        if isinstance(duration, bool) or not isinstance(duration, (int, float)) or duration < 0:
            raise ConfigError(f'duration = {duration!r}: must be a number >= 0 (s)')
        self.plan = self.grid = None
        self.n_grid = 0
        #: the reference past the grid and the plan's motion (:meth:`_row`)
        self._still = None
        self.last_k = -1
        self.last_msg = None
        self.waiting_for = '/clock from the plant'
        self.pub_ref = self.create_publisher(JointTrajectory, TOPICS['reference'], self.qos)
        self._cdr_ref = ReferenceCdr()
        self.pub_plan = self.create_publisher(JointTrajectory, TOPICS['plan'], QOS_LATCHED)
        #: /clock, subscribed only while anyone subscribes to /reference (in-process, on the
        #: bus, always: a delivery there costs a call); else the plant does not even build it
        #: recorded (wait_for_recorder: the recorder will subscribe to /reference), subscribed
        #: from the start, as every other subscription of a recorded run: a subscription made
        #: once the recorder shows up could be matched by the plant's /clock publisher only
        #: after tick 0 (seen: the first 34 ticks' /reference missing from a recording)
        self.follow = self.bus is None and not self.run['wait_for_recorder']
        self.clock_sub = None
        self._peers_seen, self._peers_gone_since, self._peers_next = False, None, 0.0
        if not self.follow:
            self.clock_sub = self.subscribe(ClockMsg, TOPICS['clock'], self._on_clock, self.qos) \
                or True
        self._follow_listeners()
        n = n_ticks(cfg, cfg.case, float(duration) or None)

        def build():
            # the inverse kinematics and the quintic, on the run's tick grid (the kernels)
            from uam_control.trajectory import case_plan
            self.plan = case_plan(cfg)
            self.grid = self._grid(n)
            self.n_grid = self.grid.t.shape[0]

        def latch():
            self.pub_plan.publish(plan_msg(self.grid))
            self.get_logger().info(f'{cfg.case}: {self.plan!r}, {self.n_grid} ticks latched on /plan')
            early, self._early = self._early, []
            for m in early:
                try:
                    self._on_clock(m)
                except MessageError as exc:
                    self.reject(TOPICS['clock'], exc)
        #: /clock messages that came before the plan was made
        self._early: list = []
        self.build_core(build, latch)

    def _grid(self, N: int):
        """The plan on the run's ticks 0..N-1, as :func:`uam_sim.simulate.simulate` samples it.

        Past its own duration a plan is held at the goal (``CartesianPlan.sample``), so a run
        longer than the plan gets the plan's grid and one point more, the held one, which the
        controller keeps beyond the last point: a 10-minute run latches 5 thousand points,
        not 600 thousand. Checked here at the run's last tick (bit for bit); a plan that is
        not held would get every tick of the run instead.
        """
        from uam_control.trajectory import PlanSample
        dt = self.dt
        K = int(round(self.plan.duration / dt)) + 1      # the plan's own ticks
        if N <= K + 1:
            return self.plan.sample_grid(dt, (N - 1) * dt)
        grid = self.plan.sample_grid(dt)
        held = self.plan.sample(K * dt)
        last = self.plan.sample((N - 1) * dt)
        fields = ('X_d', 'Xd_d', 'Xdd_d', 'q_d', 'qd_d', 'qdd_d')
        if not all(np.array_equal(getattr(held, f), getattr(last, f)) for f in fields):
            self.get_logger().warning('the plan is not held after its duration: latching every '
                                      f'tick of the run ({N})')
            return self.plan.sample_grid(dt, (N - 1) * dt)
        return PlanSample(t=np.append(grid.t, K * dt),
                          **{f: np.vstack([getattr(grid, f), getattr(held, f)[None]])
                             for f in fields})

    def _follow_listeners(self) -> None:
        """Subscribe to /clock while /reference has a subscriber (the recorder, a monitor),
        unsubscribe when it has none any more (unrecorded runs only, see :attr:`follow`)."""
        if not self.follow:
            return
        want = self.pub_ref.get_subscription_count() > 0
        if want and self.clock_sub is None:
            self.clock_sub = self.subscribe(ClockMsg, TOPICS['clock'], self._on_clock, self.qos)
        elif not want and self.clock_sub is not None:
            self.destroy_subscription(self.clock_sub)
            self.clock_sub = None
            self.last_msg = None

    def check(self, now: float) -> None:
        self._follow_listeners()
        if self.clock_sub is None:
            # serving the latched plan only: nothing to wait for, no time limit (the run's
            # end, or a failure, comes on /run_status)
            self.t_created = self.t_last = now
            self._watch_peers(now)
        super().check(now)

    def _watch_peers(self, now: float) -> None:
        """Serving /plan only, the planner ends on the run's ``done`` on /run_status. Should
        that never reach it (the plant's status writer matched this node's reader too late to
        deliver it before the plant left, under load: seen once in CI, where the planner then
        stayed up until the test's timeout), it ends once the run's other nodes have been gone
        from the graph for ``lockstep_timeout`` s."""
        if now < self._peers_next or self.exit_code is not None:
            return
        self._peers_next = now + GRAPH_SCAN_PERIOD
        try:
            names = {n for n, _ in self.get_node_names_and_namespaces()}
        except Exception:  # noqa: BLE001 - the context going down
            return
        if names & PEERS:
            self._peers_seen, self._peers_gone_since = True, None
        elif self._peers_seen:
            self._peers_gone_since = self._peers_gone_since or now
            if now - self._peers_gone_since >= self.run['lockstep_timeout']:
                self.get_logger().warning(
                    f'no done on /run_status, but {", ".join(sorted(PEERS))} have left the graph '
                    f'{self.run["lockstep_timeout"]:g} s ago: ending')
                self.finish('run complete (its end seen in the graph, not on /run_status)')

    def awaiting(self) -> str:
        return self.waiting_for if self.clock_sub is not None else \
            'the end of the run on /run_status (serving /plan)'

    def _row(self, k: int) -> dict:
        if k < self.n_grid:
            g = self.grid
            return {f: getattr(g, f)[k] for f in ('X_d', 'Xd_d', 'Xdd_d', 'q_d', 'qd_d', 'qdd_d')}
        t = k * self.dt
        if t <= self.plan.still_after:
            return self.plan.sample(t).as_dict()
        # past the grid and the motion: the goal at rest, sampled once (a run longer than its
        # case, such as a soak, sampled every tick: 7 % of a composed process in a 20 s run)
        if self._still is None:
            self._still = self.plan.sample(t).as_dict()
        return self._still

    def _on_clock(self, msg: ClockMsg) -> None:
        if self.exit_code is not None:
            return
        if not self.core_ready:
            # (a plant that does not wait for the planner's ready: answered once the plan is)
            self._early.append(msg)
            return
        k = stamp_tick(msg.clock, self.dt_ns, TOPICS['clock'])
        check_order(k, self.last_k, TOPICS['clock'], self.sync.max_ahead)
        self.touch()
        if k == self.last_k:       # the plant re-sent a tick: answer again
            if self.last_msg is not None:
                self.pub_ref.publish(self.last_msg)
            return
        missed = range(self.last_k + 1, k) if not self.sync.paced else ()
        self.last_k = self.sim_k = k
        if not self.wanted(self.pub_ref):
            self.last_msg = None   # nobody listens: no message built
            return
        # lockstep: every tick has its reference. Ticks whose /clock did not reach this node
        # (its subscription matched by the plant a little after tick 0, under load: seen, 3
        # ticks) get theirs first, in order, from the same table
        for j in missed:
            self.publish_packed(self.pub_ref, self._cdr_ref.pack, reference_msg,
                                tick_stamp(j, self.dt_ns), self._row(j))
        self.last_msg = self.publish_packed(self.pub_ref, self._cdr_ref.pack, reference_msg,
                                            msg.clock, self._row(k))


def main(argv=None) -> int:
    return run_main('planner', __doc__.splitlines()[0], lambda: [PlannerNode()], argv)


if __name__ == '__main__':
    sys.exit(main())
