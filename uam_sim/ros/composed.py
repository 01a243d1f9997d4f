"""All nodes of a run composed in one process, on one executor.

Hosts the controller, the planner, the plant and, when the controller uses it (FONTSM-DOB),
the observer: the same node classes, topics, QoS and parameters as the separate
executables (see their module docstrings), spun together on
``rclpy.experimental.EventsExecutor`` (with ``spin_once``; its ``spin()`` never runs a
callback in this rclpy). One process avoids the inter-process hops: about 3-4x faster in
lockstep and the only way the 1 kHz real-time loop keeps up on two cores.

Every ``-p`` and ``--params-file`` applies to all hosted nodes (each declares what it
uses). The process ends with the plant's run: exit 0 when it completed, else the exit
code of the first node that failed (3 a lockstep timeout, 1 an error), with a line
``composed: node '<name>' failed (exit <code>): <reason>`` on stderr.

The nodes hand their messages to each other in-process (``common.LocalBus``, like rclcpp's
intra-process communication: no serialization, no DDS between them) and publish on DDS
only what a subscriber outside the process (the recorder, a monitor) is matched to; the loop
topics are then not received from other processes. A recorder with ``bundle:=true`` has
what the nodes publish in one DDS message a tick, the tick bundle
(``uam_control.ros.bundle``), written once the tick's in-process deliveries are done. ``--no-intra-process`` (before
``--ros-args``) turns it off: every message over DDS, as between separate processes.

Parameters of its own: ``observer`` (string: auto | on | off, default auto = only when the
controller uses the estimate).
"""
from __future__ import annotations

import sys

from uam_control.ros.common import LocalBus, declare, run_main
from uam_control.ros.controller_node import ControllerNode
from uam_control.ros.observer_node import ObserverNode
from uam_control.ros.planner_node import PlannerNode
from uam_sim.ros.plant_node import PlantNode


def add_arguments(parser) -> None:
    parser.add_argument('--no-intra-process', action='store_true',
                        help='every message between the hosted nodes over DDS (default: '
                             'handed over in-process)')


def make_nodes(args=None) -> list:
    from uam_control.config import ConfigError
    if args is not None and args.no_intra_process:
        LocalBus.deactivate()
    else:
        LocalBus.activate()   # before the nodes: their loop topics go through it
    controller = ControllerNode()
    want = declare(controller, 'observer', 'auto',
                   'composed only: host the observer (auto: when the controller uses it, on, off)')
    if want not in ('auto', 'on', 'off'):
        raise ConfigError(f"observer = {want!r}: must be auto, on or off")
    nodes = [controller, PlannerNode()]
    if want == 'on' or (want == 'auto' and controller.uses_observer):
        nodes.append(ObserverNode())
    nodes.append(PlantNode())  # last: its first tick goes out when the others exist
    return nodes


def main(argv=None) -> int:
    return run_main('composed', __doc__.splitlines()[0], make_nodes, argv,
                    add_arguments=add_arguments)


if __name__ == '__main__':
    sys.exit(main())
