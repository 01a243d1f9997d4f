"""The protocol every node shares, and the names of its parts (re-exported from the modules
that hold them: :mod:`~uam_control.ros.interface` names, types, QoS, status words, exit
codes; :mod:`~uam_control.ros.messages` message <-> array helpers and stamps;
:mod:`~uam_control.ros.localbus`; :mod:`~uam_control.ros.params`;
:mod:`~uam_control.ros.node` RunNode; :mod:`~uam_control.ros.ticksync` lockstep and real
time; :mod:`~uam_control.ros.runlog`; :mod:`~uam_control.ros.spin` the spin loop and main).

Topics (all messages are standard common_interfaces types)
----------------------------------------------------------
========================  ==================================  =========================  ==========
topic                     type                                publisher                  QoS
========================  ==================================  =========================  ==========
/clock                    rosgraph_msgs/Clock                 plant (while subscribed)   STREAM
/joint_states             sensor_msgs/JointState              plant                      STREAM
/motor_states             sensor_msgs/JointState              plant                      STREAM
/contact_wrench           geometry_msgs/WrenchStamped         plant                      STREAM
/ee_accel                 geometry_msgs/AccelStamped          plant                      STREAM
/disturbance              geometry_msgs/WrenchStamped         plant                      STREAM
/base_accel               geometry_msgs/AccelStamped          plant                      STREAM
/odometry                 nav_msgs/Odometry                   plant (engine uam)         STREAM
/imu                      sensor_msgs/Imu                     plant (engine uam)         STREAM
/plant_status             std_msgs/Float64MultiArray          plant                      STREAM
/reference                trajectory_msgs/JointTrajectory     planner (while subscribed) STREAM
/plan                     trajectory_msgs/JointTrajectory     planner                    LATCHED
/disturbance_estimate     geometry_msgs/WrenchStamped         observer                   STREAM
/effort_command           sensor_msgs/JointState              controller                 STREAM
/controller_state         std_msgs/Float64MultiArray          controller (while subscr.) STREAM
/run_status               std_msgs/String                     plant (any node on error)  STATUS
========================  ==================================  =========================  ==========

QoS: STREAM = reliable, keep_last 10, volatile in lockstep (nothing is lost; at most two
ticks are in flight); in real time the loop topics (all STREAM topics but
/controller_state, which the plant logs) use keep_last 1 (QOS_LATEST: the newest sample
only, no backlog). LATCHED = reliable, keep_last 1,
transient_local (a late subscriber still gets the plan, or the latest plant status). STATUS = reliable, keep_last 5,
transient_local (a node that starts or joins late still learns that the run ended).
Those depths are the subscriptions'. Every volatile publisher of a RunNode keeps the last
``PUBLISHER_DEPTH`` (5000) samples instead (:meth:`RunNode.create_publisher`): a reader
that fell behind (the recorder, under load) is repaired by the reliable protocol from
that history instead of losing samples (keep_last 10 lost one or two here under heavy
load; 1000 lost stretches whenever a repair came after Fast DDS's 3 s heartbeat: see
:mod:`uam_control.tools.run.dds_profile`). The readers' own depth, and so the lockstep and real-time semantics, is unchanged.
/plant_status is published with keep_last 100 (two statuses go out back to back at the end;
10 s of statuses at the default rate, for a recorder that fell behind).

Recording (``wait_for_recorder``)
---------------------------------
A recorder only gets what is published after DDS has matched its subscription with the
publisher (seconds after start-up here). With ``wait_for_recorder: true`` (``uam-case``
sets it) nothing of a run is lost or doubled:

* every node is *ready* when, for each of its publishers on the stack's topics, the
  recorder (node ``recorder_node``) subscribes (:func:`uam_control.ros.recorder.missing_recorder`)
  and the publisher has matched every subscription of the run's nodes the graph shows on
  its topic (:meth:`RunNode.run_subscriptions`: a listener outside the run's partition
  never matches, and must not hold tick 0 back); and
  each of its subscriptions (but /run_status) has matched a publisher; all of it for
  ``ready_settle`` s (0.5: the other side of a match can come a little later; DDS repairs
  what it drops meanwhile from the history above). It then says ``ready <node>`` on
  /run_status (every node does, with or without a recorder; the wait for the recorder
  only with ``wait_for_recorder``);
* the plant, the clock of the run, publishes tick 0 only when it is ready itself and has
  heard ``ready`` from every node of ``wait_for_nodes`` (``planner,observer,controller``;
  the launcher sets it). In lockstep nothing is published before tick 0 but the latched
  /plan and /run_status, which a late subscriber still gets; so each node's wait for the
  recorder on its own publishers, before the plant's tick 0, is what makes the recording
  complete from tick 0 on, and the peers' matched subscriptions make tick 0 arrive at
  the first sending (no re-sends: every tick's message is recorded once).

Not ready within ``startup_timeout`` ends the node with exit code 3 and a message naming
what is missing (``the recorder does not record /clock, ... yet``, ``no 'ready' from
observer``). At the end every node waits until its publishers' last samples are
acknowledged by every subscriber (``wait_for_all_acked``, up to 5 s with
``wait_for_recorder``, else 1 s: a recorder behind under load still gets them; Fast DDS
acknowledges at its next heartbeat, up to 3 s later, while the samples themselves arrived
at once), logs ``published {topic: count, ...}`` (its stack publications, for people)
and writes its end record (``end_record``: :func:`uam_control.ros.spin.end_record`), whose
counts ``uam-case`` compares with what the recorder recorded.

Stamps and ticks
----------------
Every message of tick k is stamped ``t_k = k dt`` on the simulation timeline, the time the
plant publishes on ``/clock`` (``k * round(dt * 1e9)`` ns). Nodes compute with
``k * dt`` recovered from the stamp, exactly as :func:`uam_sim.simulate.simulate` does, and
never read their own clock for a stamp, so a run does not depend on ``use_sim_time``
(set it true, as the launcher does, so that logs and tools agree with the stamps).
Frames: ``body`` is the quadrotor body frame of the model (x forward, z down); task
vectors [x, z] go to the x and z fields of the geometry messages, y stays 0.

Lockstep protocol
-----------------
The plant publishes tick k (/joint_states and /contact_wrench first, then /clock and the
other measurements, each only while someone subscribes) and waits for the
``/effort_command`` stamped k; the observer answers the measurements k (after the command
k-1) with ``/disturbance_estimate`` k, the controller answers the full set of tick k (its
reference: point k of the latched ``/plan``) with ``/effort_command`` k and, while someone
subscribes, ``/controller_state`` k; the planner, off this path, answers ``/clock`` k with
``/reference`` k while someone subscribes to it. Each node processes ticks strictly in
order (:class:`~uam_control.ros.ticksync.Lockstep`) and caches its last answer: while the plant waits it re-publishes tick k every
``resend_period`` s, and a node that sees a tick again re-publishes its cached answer (this
covers the discovery race at start-up; in a healthy run nothing is re-sent after tick 0).
Nothing for ``lockstep_timeout`` s (wall clock) ends the node with exit code 3 and a message
naming the missing topic; before the first tick the limit is ``startup_timeout``.
At the end the plant publishes ``done`` on ``/run_status`` and every node exits 0; a node
that fails publishes ``failed <node>: <reason>`` and the others exit with code 4. A planner
that only serves ``/plan`` (no time limit of its own) also ends, 0, once the plant, observer
and controller have been gone from the graph for ``lockstep_timeout`` s: a ``done`` that
never reached it (its reader matched too late) does not keep it up.

In-process delivery (composed)
------------------------------
When the nodes share a process (``uam_sim.ros.composed``), their messages to each other
go through a :class:`LocalBus`, as rclcpp's intra-process communication does: a publication
is handed to the subscription callbacks of the nodes in the process directly (the same
message object, read-only, no serialization, no DDS), queued and delivered by the spin
loop in publication order; it is also published on DDS when a subscriber outside the
process is matched (the recorder, a monitor), as its packed bytes where the node has a
packer (``RunNode.publish_packed``), so a recording is the same. A recorder started with
``bundle:=true`` (``uam-case`` does, composed) takes none of those topics: the process
collects each publication's bytes as it is made and, once the tick's in-process deliveries
are done, writes them to it in one message, the tick bundle (:mod:`uam_control.ros.bundle`:
one DDS write a tick instead of one per topic). The subscriptions
of composed nodes on the loop topics are local only: a message from another process on
them is not received. Everything else (/run_status, the readiness barrier, QoS of what goes
out) is unchanged; a lockstep run gives the same numbers either way (tested).

Bad messages
------------
Every subscription of the stack goes through :meth:`RunNode.subscribe`: a message that
cannot be used raises :class:`MessageError` with a ``kind`` and is *rejected*: dropped,
counted per (topic, kind), and logged once per kind and topic (a warning naming the
topic, the field and the value; the same fault at 1 kHz is not logged again). At the end
each node logs ``rejected {topic kind: count}``. The kinds: ``non_finite`` (NaN, Inf),
``wrong_length``, ``not_numbers``, ``names`` (joint names other than the expected ones, in
that order), ``layout`` (a Float64MultiArray of other columns), ``stamp_off_grid`` (a stamp
between two ticks), ``stamp_stale`` (a tick older than the one a node has already
computed: out of order), ``stamp_future`` (in lockstep, more than ``MAX_AHEAD`` ticks ahead
of the node's last one; in real time there is no such limit: a node starved of CPU for a
second legitimately finds the run that far ahead). A message of the tick a node computed last is a re-send (above), not a
fault. What a node does instead of the rejected message (a safe command, a held
estimate, the plant's command watchdog) is in each node's docstring.

Loop integrity
--------------
Only a run's own nodes drive its loop (docs/decisions.md, "Loop integrity"). Each topic but
/run_status has one publisher in a run (:data:`~uam_control.ros.interface.TOPIC_PUBLISHER`);
every subscription of a node on such a topic (over DDS: in-process deliveries are the
process's own) is watched:

* a message that comes while more than one publisher is matched on its topic cannot be told
  to be the run's (rclpy's message info has no publisher GID) and is never used; in
  lockstep a second publisher matched during the run (checked on every message and every
  ``poll``), or a second, different command for a tick the plant has applied, ends the run:
  ``fail`` with EXIT_CONFLICT (5), ``conflict on <topic>: 2 publishers matched (<node>
  (gid ...), ...); only the run's <owner> may publish it``, so the recording ends with that
  on /run_status and is marked cut short. In real time the run goes on: the node says
  ``conflict <node>: ...`` on /run_status once per topic, rejects the topic's messages while
  the conflict lasts (kind ``conflict``), and a plant left without commands goes to its safe
  torque (command watchdog);
* once a second, the node looks at the graph's publishers of each watched topic and logs
  once, with node name and GID, each one that is not the run's own (``foreign_publishers``
  in its end record). Under ``uam-case`` these are never matched: the run's stack topics
  are in a DDS partition of its own (the launcher's Fast DDS profile), which a stray
  publisher cannot join by accident.

Parameters are fixed for the run: declared read-only, and a set-parameters callback refuses
the rest with the reason (:func:`uam_control.ros.params.refuse_changes`; docs/parameters.md).
"""
from __future__ import annotations

from uam_control.ros.interface import (BODY_FRAME, CONTROLLER_STATE_FIELDS, EXIT_ABORTED,  # noqa: F401
                                       EXIT_ERROR, EXIT_OK, EXIT_TIMEOUT, JOINT_NAMES,
                                       MAX_AHEAD, MESSAGE_ERROR_KINDS, MODES, MOTOR_NAMES,
                                       PLANT_STATUS_FIELDS, PUBLISHER_DEPTH, REFERENCE_NAMES,
                                       STACK_TOPIC_NAMES, STATUS_DONE, STATUS_FAILED,
                                       STATUS_READY, TOPICS)
from uam_control.ros.localbus import LocalBus  # noqa: F401
from uam_control.ros.messages import (MessageError, accel_msg, accel_xz, check_order,  # noqa: F401
                                      column_labels, dt_nanoseconds, joint_state_arrays,
                                      joint_state_msg, labelled_arrays, labelled_msg,
                                      reference_arrays, reference_msg, reference_point,
                                      stamp_tick, tick_stamp, wrench_msg, wrench_xz)
from uam_control.ros.node import (QOS_LATCHED, QOS_LATEST, QOS_PLANT_STATUS,  # noqa: F401
                                  QOS_STATUS, QOS_STREAM, STOP, RunNode)
from uam_control.ros.params import (NODE_SECTIONS, declare, declare_config,  # noqa: F401
                                    declare_run_parameters)
from uam_control.ros.runlog import load_run_log, save_run_log  # noqa: F401
from uam_control.ros.spin import make_executor, run_main, spin_nodes  # noqa: F401
from uam_control.ros.ticksync import Lockstep, Realtime, TickBuffer, TickSync, tick_sync  # noqa: F401
