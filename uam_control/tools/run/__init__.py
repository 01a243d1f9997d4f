"""The parts of ``uam-case`` (:mod:`uam_control.tools.launcher`), one job each.

* :mod:`~uam_control.tools.run.options`: the options of a run, checked once, and the plan
  that follows from them and the configuration (nothing is started before both pass);
* :mod:`~uam_control.tools.run.dds_profile`: the run's Fast DDS profile (discovery
  timing, the run's DDS partition);
* :mod:`~uam_control.tools.run.commands`: the environment and command lines of the
  recorder and the nodes, and the session description the recorder writes;
* :mod:`~uam_control.tools.run.supervise`: starting, watching and ending the processes,
  and which process failed first;
* :mod:`~uam_control.tools.run.progress`: the simulated time on stderr, followed over
  /plant_status (the only part that imports rclpy);
* :mod:`~uam_control.tools.run.session`: what the processes left (end records, stderr)
  and the recording read against it: published counts, integrity, the node that failed.

The dependencies go one way: options and dds_profile at the bottom, session and
progress on them, supervise on those; the launcher composes them all.
"""


class RunError(RuntimeError):
    """A run failed; ``node`` names the node that failed first (or None)."""

    def __init__(self, message: str, node: str | None = None):
        super().__init__(message)
        self.node = node
