#!/usr/bin/env python3
"""Profiles of the hottest paths, as text under docs/profiles/ (pyinstrument and py-spy, dev tools:
``.venv/bin/pip install pyinstrument py-spy``; ``make bench`` installs them).

    .venv/bin/python bench/profile_hot.py [--only simulate,composed] [--out docs/profiles]

* ``simulate``: pyinstrument around ``simulate(case2, fontsm_dob)`` (imports excluded):
  the call tree in percent of the run and the flat list of functions by own time;
* ``composed``: py-spy sampling (200 Hz, native frames off) the composed lockstep process of
  case2 fontsm_dob, 5 s, no recorder; folded stacks aggregated here into the functions by
  own time and by inclusive time (percent of samples), plus the split by layer (rclpy
  executor and messaging, the numpy core, message conversion).
"""
from __future__ import annotations

import argparse
import collections
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from benchlib import machine  # noqa: E402


DEBUG = False


def _header(title: str) -> str:
    m = machine()
    return (f"# {title}\n# {m['date_utc']}, {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
            f"numpy {m['numpy']}, rclpy {m['rclpy']}, commit {m['git_commit']}, "
            f"load average at start {m['loadavg_at_start']}\n\n")


def profile_simulate(out: Path) -> Path:
    from pyinstrument import Profiler
    from pyinstrument.renderers import ConsoleRenderer as TextRenderer

    from uam_control.config import load_config
    from uam_sim.simulate import simulate
    cfg = load_config()
    simulate(cfg, case="case2", controller="fontsm_dob", duration=0.2)   # warm imports, caches
    prof = Profiler(interval=0.0005)
    prof.start()
    r = simulate(cfg, case="case2", controller="fontsm_dob")
    prof.stop()
    session = prof.last_session
    tree = TextRenderer(time="percent_of_total", show_all=False, unicode=False, color=False).render(session)
    flat = TextRenderer(time="percent_of_total", flat=True, unicode=False, color=False).render(session)
    path = out / "simulate_pyinstrument.txt"
    path.write_text(_header(f"pyinstrument: simulate(case2, fontsm_dob), 5 s simulated, "
                            f"{r.meta['wall_time']:.2f} s wall under the profiler")
                    + "## call tree (percent of the run; library frames folded)\n\n" + tree
                    + "\n## functions by own time (flat)\n\n" + "\n".join(flat.splitlines()[:60]) + "\n")
    print(f"wrote {path}")
    return path


_LAYERS = (
    ("rclpy executor / messaging", ("rclpy/", "rpyutils", "_rclpy")),
    ("node glue, message building and parsing (uam_control/ros, uam_sim/ros, *_msgs)", ("uam_control/ros/", "uam_sim/ros/", "msg/_")),
    ("numpy core: plant", ("uam_sim/plant.py", "uam_sim/arm.py", "uam_sim/disturbance.py")),
    ("numpy core: controller / observer / planner", ("uam_control/controllers.py", "uam_control/observer.py",
                                                      "uam_control/fractional.py", "uam_control/trajectory.py",
                                                      "uam_control/kinematics.py")),
    ("numpy internals", ("numpy/",)),
)


def _layer(frame: str) -> str | None:
    for name, keys in _LAYERS:
        if any(k in frame for k in keys):
            return name
    return None


def profile_composed(out: Path, duration: float = 5.0) -> Path:
    from bench_stack import node_ros_args, ros_env, stop_pids
    spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    work = Path(tempfile.mkdtemp(prefix="uam_profile_"))
    raw = work / "composed.folded"
    env = ros_env(random.randrange(160, 230), work / "ros_log")
    argv = [spy, "record", "--format", "raw", "--rate", "200", "--output", str(raw), "--",
            sys.executable, "-m", "uam_control.ros.composed", "--ros-args",
            *node_ros_args("case2", "fontsm_dob", "lockstep", duration, work / "run.npz")]
    procs = {}
    try:
        with open(work / "composed.err", "wb") as fe:
            procs["py-spy"] = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL,
                                               stdout=subprocess.DEVNULL, stderr=fe,
                                               start_new_session=True)
        rc = procs["py-spy"].wait(120 + 40 * duration)
        if DEBUG:
            shutil.copy(raw, "/tmp/composed.folded")
    finally:
        stop_pids(procs)
    err = (work / "composed.err").read_text(errors="replace")
    if rc != 0 or not raw.is_file():
        raise RuntimeError(f"py-spy run failed ({rc}): {err[-800:]}")
    speed = [ln for ln in err.splitlines() if "x real time" in ln]
    own = collections.Counter()
    incl = collections.Counter()
    layers = collections.Counter()
    total = 0
    run_total = 0
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if not stack:
            continue
        n = int(n)
        # one entry per function (py-spy gives "name (file:line)"): drop the line number
        frames = [re.sub(r":\d+\)$", ")", f) for f in stack.split(";")]
        total += n
        # samples of the spin loop (common.spin_nodes); start-up and the end are excluded
        in_run = any(f.startswith("spin_nodes ") for f in frames)
        if not in_run:
            continue
        run_total += n
        own[frames[-1]] += n
        for f in set(frames):
            incl[f] += n
        # attribute the sample to the innermost frame that has a layer
        if frames[-1].startswith("spin_nodes "):
            layers["rclpy EventsExecutor, native (wait, take, deserialise, dispatch)"] += n
        else:
            for f in reversed(frames):
                lay = _layer(f)
                if lay:
                    layers[lay] += n
                    break
            else:
                layers["other"] += n
    lines = [_header(f"py-spy (200 Hz): composed lockstep, case2 fontsm_dob, {duration:g} s, no recorder")]
    lines.append(f"plant: {speed[-1].split(']: ')[-1] if speed else '(no speed line)'}\n")
    lines.append(f"samples: {total}, of them in the spin loop (the run; start-up and end excluded): {run_total}\n")
    lines.append("\n## by layer (innermost frame of a known layer, percent of run samples)\n\n")
    for k, v in layers.most_common():
        lines.append(f"{100 * v / run_total:6.1f}%  {k}\n")
    lines.append("\n## functions by own time (percent of run samples)\n\n")
    for f, v in own.most_common(40):
        lines.append(f"{100 * v / run_total:6.1f}%  {f}\n")
    lines.append("\n## functions by inclusive time (percent of run samples)\n\n")
    for f, v in incl.most_common(60):
        lines.append(f"{100 * v / run_total:6.1f}%  {f}\n")
    path = out / "composed_lockstep_pyspy.txt"
    path.write_text("".join(lines))
    shutil.rmtree(work, ignore_errors=True)
    print(f"wrote {path}")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default="simulate,composed")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "profiles")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    parts = args.only.split(",")
    t0 = time.time()
    if "simulate" in parts:
        profile_simulate(args.out)
    if "composed" in parts:
        profile_composed(args.out)
    print(f"profiles done in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
