"""docs/parameters.md: every parameter with its value in the shipped files, unit and meaning,
then the nodes' topic interface and real-time scheduling: ``python -m uam_control.tools.paramdoc > docs/parameters.md``
(test/test_docs.py checks it is current)."""
from __future__ import annotations

import sys

from uam_control import realtime
from uam_control.config import Config, describe_parameters, flatten, load_config, to_dict
from uam_control.ros.interface import interface_parameters_markdown


def parameters_markdown(cfg: Config | None = None) -> str:
    """docs/parameters.md: every parameter with its value in the shipped files, unit and meaning."""
    cfg = cfg or load_config()
    flat = flatten(to_dict(cfg))
    out = ["# Parameters", "",
           "Generated from `uam_control/config.py` (units, descriptions) and `config/uam.yaml` + "
           "`config/profile_tuned.yaml` (values) by `python -m uam_control.tools.paramdoc`; "
           "`test/test_docs.py` checks it is current. Every parameter is required: the YAML files "
           "are the only place defaults live.", "",
           "| parameter | value | unit | meaning |", "|---|---|---|---|"]
    for name, unit, desc in describe_parameters():
        out.append(f"| `{name}` | `{flat[name]}` | {unit} | {desc} |")
    return ("\n".join(out) + "\n\n" + interface_parameters_markdown() + "\n"
            + realtime.markdown() + "\n" + RUNTIME_CHANGES + "\n")


#: docs/parameters.md, after the table: what a node does with a parameter set while it runs.
RUNTIME_CHANGES = """## Changes at run time

Every parameter of every node (the table above as ROS parameters, `profile`, and the
run-level ones: `mode`, `duration`, the time limits, `wait_for_*`, `log_npz`, `end_record`,
`rt_priority`, `rt_cpus`, the controller's `hold_limit`, the plant's `command_watchdog` ...)
is fixed for the run.
They are declared read-only: `ros2 param describe /controller controller.fontsm_dob.k`
says so, and `ros2 param set` answers `Setting parameter failed: Trying to set a read-only
parameter: controller.fontsm_dob.k`. `use_sim_time`, which rclpy declares itself, is refused
by a set-parameters callback with the reason (`use_sim_time: fixed for the run: ...`); each
refusal is logged by the node and counted in its end record (`parameters_refused`), and
`uam-case` lists them in the run's `metrics.json`.

Why none is applied, not even the gains in real time: a run is what its configuration says.
The recording's session description holds every parameter as the run started, `uam-analyze`
and the study cache reproduce a run from it, and a lockstep run equals the in-process
result of that configuration; a gain changed mid-run would make all three wrong without
a trace. Gains are tuned between runs (`uam-study`, `config/study_tune.yaml`), each a
configuration of its own. Applying a change would need: validation as the config does it,
the change stamped with the tick it takes effect at, recorded (/parameter_events is not,
today) and read by the analysis per segment; none of that exists, so nothing is applied."""



if __name__ == "__main__":  # pragma: no cover - documentation helper
    sys.stdout.write(parameters_markdown())
