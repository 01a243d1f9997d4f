#!/usr/bin/env python3
"""Profiles of the hottest paths, as text under docs/profiles/ (pyinstrument and py-spy, dev tools:
``.venv/bin/pip install pyinstrument py-spy``; ``make bench`` installs them).

    .venv/bin/python bench/profile_hot.py [--only simulate,composed,separate] [--out docs/profiles]

* ``simulate``: pyinstrument around ``simulate(case2, fontsm_dob)`` (imports excluded):
  the call tree in percent of the run (simulate_pyinstrument.txt); py-spy (1 kHz) of the
  same in a process of its own: the split by part and the functions by own and by
  inclusive time (simulate_pyspy.txt);
* ``composed``: py-spy sampling (500 Hz, native frames off) the composed lockstep process of
  case2 fontsm_dob, 5 s, no recorder (and again with ``--no-intra-process``, every message
  over DDS, when the composed process has that option); folded stacks aggregated here into the functions by
  own time and by inclusive time (percent of samples), plus the split by layer (rclpy
  executor and messaging, the numpy core, message conversion);
* ``separate``: py-spy (200 Hz) on each of the four node processes of a lockstep run at once,
  no recorder: how busy each process is and where its time goes
  (separate_lockstep_pyspy.txt).
"""
from __future__ import annotations

import argparse
import collections
import os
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
    path = out / "simulate_pyinstrument.txt"
    path.write_text(_header(f"pyinstrument: simulate(case2, fontsm_dob), 5 s simulated, "
                            f"{r.meta['wall_time']:.2f} s wall under the profiler")
                    + "## call tree (percent of the run; library frames folded)\n\n" + tree)
    print(f"wrote {path}")
    # the flat view (functions by own time) from py-spy, in a process of its own
    work = Path(tempfile.mkdtemp(prefix="uam_profile_"))
    code = ("import sys; sys.path.insert(0, %r)\n"
            "from uam_control.config import load_config\nfrom uam_sim.simulate import simulate\n"
            "cfg = load_config()\nfor c in ('fontsm_dob',):\n    simulate(cfg, case='case2', controller=c)\n" % str(ROOT))
    raw = _pyspy(work, [sys.executable, "-c", code], dict(os.environ, PYTHONPATH=str(ROOT)), 300, rate=1000)
    text = _summarise(raw, "simulate (uam_sim/simulate.py)", "simulate()", _SIM_LAYERS)
    shutil.rmtree(work, ignore_errors=True)
    path2 = out / "simulate_pyspy.txt"
    path2.write_text(_header("py-spy (1 kHz): simulate(case2, fontsm_dob), 5 s simulated, set-up included") + text)
    print(f"wrote {path2}")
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


def _pyspy(work: Path, argv: list, env: dict, timeout: float, rate: int = 200) -> Path:
    """Run ``argv`` under ``py-spy record`` (raw folded stacks); the folded file."""
    from bench_stack import stop_pids
    spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    raw = work / "profile.folded"
    procs = {}
    try:
        with open(work / "profiled.err", "wb") as fe:
            procs["py-spy"] = subprocess.Popen(
                [spy, "record", "--nonblocking", "--format", "raw", "--rate", str(rate), "--output", str(raw), "--", *argv],
                env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=fe,
                start_new_session=True)
        rc = procs["py-spy"].wait(timeout)
    finally:
        stop_pids(procs)
    if rc != 0 or not raw.is_file():
        err = (work / "profiled.err").read_text(errors="replace")
        raise RuntimeError(f"py-spy run failed ({rc}): {err[-800:]}")
    return raw


_SIM_LAYERS = (
    ("plant RK4 (Plant.step)", ("Plant.step (",)),
    ("plant measurement (Plant.measure)", ("Plant.measure (",)),
    ("controller (step)", ("ImpedanceController.step (",)),
    ("observer (step, command)", ("DisturbanceObserver.",)),
    ("planning (grid, IK)", ("trajectory.py", "kinematics.py")),
)


def _summarise(raw: Path, anchor: str, what: str, layers_def, innermost_first: bool = False,
               native_label: str | None = None) -> str:
    """Own and inclusive time per function (percent of the samples under ``anchor``) and the
    split into ``layers_def`` (name, substrings): a sample counts for the first (outermost) or,
    with ``innermost_first``, the innermost frame that matches."""
    own, incl, layers = collections.Counter(), collections.Counter(), collections.Counter()
    total = run_total = 0
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if not stack or not n.isdigit():
            continue        # not a folded-stack line
        n = int(n)
        # one entry per function (py-spy gives "name (file:line)"): drop the line number
        frames = [re.sub(r":\d+\)$", ")", f) for f in stack.split(";")]
        total += n
        if anchor not in frames:
            continue
        frames = frames[frames.index(anchor):]
        run_total += n
        own[frames[-1]] += n
        for f in set(frames):
            incl[f] += n
        if native_label and frames[-1] == anchor:
            layers[native_label] += n
            continue
        for f in (reversed(frames) if innermost_first else frames):
            hit = next((name for name, keys in layers_def if any(k in f for k in keys)), None)
            if hit:
                layers[hit] += n
                break
        else:
            layers["other"] += n
    if not run_total:
        return f"no samples under {anchor}\n"
    lines = [f"samples: {total}, of them in {what}: {run_total} (the percentages below)\n",
             "\n## by part\n\n"]
    lines += [f"{100 * v / run_total:6.1f}%  {k}\n" for k, v in layers.most_common()]
    lines.append("\n## functions by own time\n\n")
    lines += [f"{100 * v / run_total:6.1f}%  {f}\n" for f, v in own.most_common(40)]
    lines.append("\n## functions by inclusive time\n\n")
    lines += [f"{100 * v / run_total:6.1f}%  {f}\n" for f, v in incl.most_common(60)]
    return "".join(lines)


def profile_composed(out: Path, duration: float = 5.0, dds: bool = False) -> Path:
    """``dds``: ``--no-intra-process`` (every message between the hosted nodes over DDS)."""
    from bench_stack import node_ros_args, ros_env
    work = Path(tempfile.mkdtemp(prefix="uam_profile_"))
    env = ros_env(random.randrange(160, 230), work / "ros_log")
    argv = [sys.executable, "-m", "uam_sim.ros.composed", *(["--no-intra-process"] if dds else []),
            "--ros-args",
            *node_ros_args("case2", "fontsm_dob", "lockstep", duration, work / "run.npz")]
    raw = _pyspy(work, argv, env, 120 + 40 * duration, rate=500)
    err = (work / "profiled.err").read_text(errors="replace")
    speed = [ln for ln in err.splitlines() if "x real time" in ln]
    text = _summarise(raw, "spin_nodes (uam_control/ros/common.py)",
                      "the spin loop (the run; start-up and end excluded)", _LAYERS,
                      innermost_first=True,
                      native_label="rclpy EventsExecutor, native (wait, take, deserialise, dispatch)")
    shutil.rmtree(work, ignore_errors=True)
    path = out / ("composed_lockstep_dds_pyspy.txt" if dds else "composed_lockstep_pyspy.txt")
    how = "every message over DDS (--no-intra-process)" if dds else "in-process hand-over between the nodes"
    path.write_text(_header(f"py-spy (500 Hz): composed lockstep, case2 fontsm_dob, {duration:g} s, "
                            f"no recorder, {how}")
                    + f"plant: {speed[-1].split(']: ')[-1].split('; wrote')[0] if speed else '(no speed line)'}\n"
                    + text)
    print(f"wrote {path}")
    return path


def profile_separate(out: Path, duration: float = 12.0, window: float = 5.0, rate: int = 200) -> Path:
    """py-spy on each of the four node processes of a lockstep run (no recorder), all at
    once for ``window`` s well into the run. py-spy leaves idle samples out, so a node's
    sample count over ``rate * window`` is the share of a core it was busy."""
    from bench_stack import MODULES, node_ros_args, ros_env, stop_pids
    work = Path(tempfile.mkdtemp(prefix="uam_profile_"))
    env = ros_env(random.randrange(160, 230), work / "ros_log")
    args = node_ros_args("case2", "fontsm_dob", "lockstep", duration, work / "run.npz")
    spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    names = ("planner", "observer", "controller", "plant")
    procs: dict[str, subprocess.Popen] = {}
    try:
        for n in names:
            with open(work / f"{n}.err", "wb") as fe:
                procs[n] = subprocess.Popen([sys.executable, "-m", MODULES[n], "--ros-args", *args],
                                            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                            stderr=fe, start_new_session=True)
        deadline = time.monotonic() + 120
        while "running" not in (work / "plant.err").read_text(errors="replace"):
            if time.monotonic() > deadline or procs["plant"].poll() is not None:
                raise RuntimeError("separate: the run did not start: "
                                   + (work / "plant.err").read_text(errors="replace")[-800:])
            time.sleep(0.05)
        time.sleep(1.0)
        spies = {n: subprocess.Popen([spy, "record", "--nonblocking", "--format", "raw", "--rate", str(rate),
                                      "--duration", str(int(window)), "--output", str(work / f"{n}.folded"),
                                      "--pid", str(procs[n].pid)],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, start_new_session=True)
                 for n in names}
        for p in spies.values():
            p.wait(60 + window)
        rc = procs["plant"].wait(120 + 10 * duration)
    finally:
        stop_pids(procs)
    err = (work / "plant.err").read_text(errors="replace")
    speed = [ln for ln in err.splitlines() if "x real time" in ln]
    if rc != 0:
        raise RuntimeError(f"separate: plant exited {rc}: {err[-800:]}")
    parts = []
    for n in names:
        raw = work / f"{n}.folded"
        if not raw.is_file():
            parts.append(f"\n# {n}: no profile (py-spy failed)\n")
            continue
        samples = sum(int(ln.rpartition(" ")[2]) for ln in raw.read_text().splitlines()
                      if ln.rpartition(" ")[2].isdigit())
        text = _summarise(raw, "spin_nodes (uam_control/ros/common.py)", "the spin loop", _LAYERS,
                          innermost_first=True,
                          native_label="rclpy EventsExecutor, native (wait, take, deserialise, dispatch)")
        parts.append(f"\n# {n}: busy {100 * samples / (rate * window):.0f} % of a core "
                     f"({samples} samples in {window:g} s at {rate} Hz)\n\n" + text)
    shutil.rmtree(work, ignore_errors=True)
    path = out / "separate_lockstep_pyspy.txt"
    path.write_text(_header(f"py-spy ({rate} Hz, each node process, {window:g} s at once): lockstep, "
                            f"separate processes, case2 fontsm_dob, {duration:g} s, no recorder")
                    + f"plant: {speed[-1].split(']: ')[-1].split('; wrote')[0] if speed else '(no speed line)'}"
                    + " (slowed by the four profilers)\n" + "".join(parts))
    print(f"wrote {path}")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default="simulate,composed,separate")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "profiles")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    parts = args.only.split(",")
    t0 = time.time()
    if "simulate" in parts:
        profile_simulate(args.out)
    if "composed" in parts:
        profile_composed(args.out)
        from bench_stack import composed_has_dds_flag
        if composed_has_dds_flag():
            profile_composed(args.out, dds=True)
    if "separate" in parts:
        profile_separate(args.out)
    print(f"profiles done in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
