#!/usr/bin/env python3
"""The node stack over ROS topics: lockstep speed, real-time timing, the recorder, start-up.

    .venv/bin/python bench/bench_stack.py [--case case2] [--controller fontsm_dob]
        [--duration 5] [--only lockstep,realtime,startup] [--json results/bench/stack.json]

Variants, each one run of the case (default: the default case, case2 with FONTSM-DOB, 5 s;
``--engine`` picks the plant's dynamics of the lockstep and realtime variants):

* lockstep, separate processes and composed, without recorder (composed also with
  ``--no-intra-process``: every message between its nodes over DDS): the nodes started here
  (``python -m <module> --ros-args --params-file config/uam.yaml --params-file
  config/profile_tuned.yaml -p ...``, as test/test_nodes.py does), the plant writing its
  log (``log_npz``): speed = simulated s / wall s of ticks 1..N-1 (the plant's meta);
* lockstep, separate and composed, with the recorder: :func:`uam_control.tools.launcher.
  run_case` (what ``uam-case`` runs): speed from the recording, messages published and
  recorded per topic;
* realtime (1 kHz), separate and composed (also over DDS), without recorder (started here, plant log):
  share of ticks stepped with the command of that very tick (``on_time``), share of
  commands back within 1 ms of their state, command latency (state k published -> command
  k received by the plant) p50, p99, max;
* realtime, separate and composed, with the recorder (run_case): the same figures from the
  recording, and the recorder's CPU share and messages lost at 1 kHz on every topic;
* start-up: ``uam-case --case C --controller X --duration 0.5`` run as a command, wall time
  from its start to the plant's ``publishing tick 0`` (and to ``running``: tick 0
  answered), separate and composed.

CPU: every process this script (or run_case) starts is sampled (``/proc/<pid>/stat``
utime + stime, every 50 ms); its CPU share is its CPU time over the running part of the
run (from the plant's ``running`` log line to its final line) divided by that wall time.

Isolation: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ROS_DOMAIN_ID of each run's
own (160..229); every process started here is ended by pid and process group (SIGINT,
then SIGKILL) in a ``finally``, also on failure.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from benchlib import machine, write_json  # noqa: E402

VENV = Path(sys.executable).resolve().parent.parent if (Path(sys.prefix) / "pyvenv.cfg").is_file() \
    else ROOT / ".venv"
MODULES = {
    "plant": "uam_sim.ros.plant_node", "planner": "uam_control.ros.planner_node",
    "observer": "uam_control.ros.observer_node", "controller": "uam_control.ros.controller_node",
    "composed": "uam_sim.ros.composed", "recorder": "uam_control.ros.recorder",
}
TARGETS = {"lockstep_separate": 1.0, "lockstep_composed": 5.0, "realtime_composed_on_time": 0.995}
_DOMAINS = list(range(160, 230))
random.shuffle(_DOMAINS)
_LOGLINE = re.compile(r"\[(?:INFO|WARN|ERROR)\] \[(\d+\.\d+)\] \[(\w+)\]: (.*)")


def next_domain() -> int:
    return _DOMAINS.pop()


def ros_env(domain: int, log_dir: Path) -> dict:
    e = dict(os.environ)
    for k in ("ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY"):
        e.pop(k, None)
    e["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    e["ROS_DOMAIN_ID"] = str(domain)
    ament = [str(VENV)] + [p for p in e.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p and p != str(VENV)]
    e["AMENT_PREFIX_PATH"] = os.pathsep.join(ament)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in e.get("PYTHONPATH", "").split(os.pathsep)
                                                     if p and p != str(ROOT)])
    e["PATH"] = str(VENV / "bin") + os.pathsep + e.get("PATH", "")
    e["PYTHONUNBUFFERED"] = "1"
    e["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    e["RCUTILS_COLORIZED_OUTPUT"] = "0"
    e["ROS_LOG_DIR"] = str(log_dir)
    return e


# ----------------------------------------------------------------------------- processes

def stop_pids(procs: dict, grace: float = 5.0) -> None:
    """SIGINT to each child's process group and pid, then SIGKILL after ``grace`` s."""
    for sig, wait in ((signal.SIGINT, grace), (signal.SIGKILL, 2.0)):
        alive = [p for p in procs.values() if p.poll() is None]
        if not alive:
            return
        for p in alive:
            for kill in (lambda: os.killpg(p.pid, sig), lambda: os.kill(p.pid, sig)):
                try:
                    kill()
                except (ProcessLookupError, PermissionError):
                    pass
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and any(p.poll() is None for p in alive):
            time.sleep(0.02)


def wait_main(procs: dict, main: str, timeout: float, grace: float = 10.0) -> int:
    """Exit code of ``procs[main]`` (waited up to ``timeout`` s), after giving the others up to
    ``grace`` s to end by themselves (stop_pids ends what is left)."""
    rc = procs[main].wait(timeout)
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline and any(p.poll() is None for p in procs.values()):
        time.sleep(0.05)
    return rc


def _cpu_ticks(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            rest = f.read().rsplit(b")", 1)[1].split()
        return int(rest[11]) + int(rest[12])   # utime + stime (fields 14, 15)
    except (OSError, IndexError, ValueError):
        return None


def _children_by_module() -> dict[int, str]:
    """pid -> stack name of this process's children that run a stack module."""
    me = os.getpid()
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat", "rb") as f:
                ppid = int(f.read().rsplit(b")", 1)[1].split()[1])
            if ppid != me:
                continue
            with open(f"/proc/{d}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        for name, mod in MODULES.items():
            if mod.encode() in argv:
                out[int(d)] = name
    return out


class CpuSampler:
    """Samples utime+stime of this process's stack children every ``period`` s (a thread)."""

    HZ = os.sysconf("SC_CLK_TCK")

    def __init__(self, period: float = 0.05):
        self.period = period
        self.samples: dict[str, list[tuple[float, float]]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)
        return False

    def _run(self):
        known: dict[int, str] = {}
        next_scan = 0.0
        while not self._stop.is_set():
            now = time.time()
            if now >= next_scan:
                known.update(_children_by_module())
                next_scan = now + 0.5
            for pid, name in list(known.items()):
                t = _cpu_ticks(pid)
                if t is None:
                    known.pop(pid)
                    continue
                self.samples.setdefault(name, []).append((now, t / self.HZ))
            self._stop.wait(self.period)

    def share(self, name: str, t0: float, t1: float) -> float | None:
        """CPU seconds of ``name`` between wall times t0 and t1 (epoch), over t1 - t0."""
        s = self.samples.get(name)
        if not s or t1 <= t0:
            return None
        t = np.array([a for a, _ in s])
        c = np.array([b for _, b in s])
        # linear between samples; clamped at the ends (a process sampled from its start to
        # its end covers any window of the run)
        return float((np.interp(t1, t, c) - np.interp(t0, t, c)) / (t1 - t0))

    def total(self, name: str) -> float | None:
        s = self.samples.get(name)
        return s[-1][1] if s else None


def plant_window(text: str) -> tuple[float | None, float | None, float | None]:
    """Epoch times of the plant's 'publishing tick 0', 'running' and final lines."""
    t_tick0 = t_run = t_end = None
    for m in _LOGLINE.finditer(text):
        t, node, msg = float(m.group(1)), m.group(2), m.group(3)
        if node != "plant":
            continue
        if msg.startswith("publishing tick 0"):
            t_tick0 = t
        elif msg.startswith("peers answered tick 0"):
            t_run = t
        elif re.match(r"\d+ ticks, ", msg):
            t_end = t
    return t_tick0, t_run, t_end


def node_ros_args(case: str, controller: str, mode: str, duration: float, log_npz: Path,
                  engine: str = "builtin") -> list[str]:
    files = [ROOT / "config" / "uam.yaml", ROOT / "config" / "profile_tuned.yaml"]
    args = []
    for f in files:
        args += ["--params-file", str(f)]
    for k, v in (("use_sim_time", "true"), ("case", case), ("controller.algorithm", controller),
                 ("mode", mode), ("duration", repr(float(duration))), ("log_npz", str(log_npz)),
                 ("engine", engine)):
        args += ["-p", f"{k}:={v}"]
    return args


def run_own(case: str, controller: str, mode: str, processes: str, duration: float,
            work: Path, timeout: float, dds: bool = False, engine: str = "builtin") -> dict:
    """Start the nodes here (no recorder), wait for the plant, read its log. ``dds``
    (composed only): ``--no-intra-process``, every message between the hosted nodes over DDS."""
    from uam_control import registry
    from uam_control.ros.common import load_run_log
    tag = f"{mode}_{processes}{'_dds' if dds else ''}_norec"
    d = work / tag
    d.mkdir(parents=True, exist_ok=True)
    npz = d / "run.npz"
    env = ros_env(next_domain(), d / "ros_log")
    if processes == "composed":
        names = ["composed"]
    else:
        names = ["planner"] + (["observer"] if registry.uses_observer(controller) else []) + \
            ["controller", "plant"]
    args = node_ros_args(case, controller, mode, duration, npz, engine)
    procs: dict[str, subprocess.Popen] = {}
    main = "composed" if processes == "composed" else "plant"
    t_launch = time.time()
    try:
        with CpuSampler() as cpu:
            for n in names:
                with open(d / f"{n}.err", "wb") as fe:
                    flags = ["--no-intra-process"] if dds and n == "composed" else []
                    procs[n] = subprocess.Popen([sys.executable, "-m", MODULES[n], *flags, "--ros-args", *args],
                                                env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                                stderr=fe, start_new_session=True)
            rc = wait_main(procs, main, timeout)
    finally:
        stop_pids(procs)
    err = (d / f"{main}.err").read_text(errors="replace")
    if rc != 0 or not npz.is_file():
        raise RuntimeError(f"{tag}: {main} exited {rc}: {err.strip().splitlines()[-3:]}")
    _, extras, meta = load_run_log(npz)
    t_tick0, t_run, t_end = plant_window(err)
    row = {"variant": tag, "mode": mode, "processes": processes + (" (all over DDS)" if dds else ""),
           "recorder": False, "engine": engine,
           "speed": meta["speed"], "wall_time": meta["wall_time"], "sim_time": meta["sim_time"],
           "ticks": meta["ticks"], "startup_s": (t_run - t_launch) if t_run else None}
    if t_run and t_end:
        row["cpu_share"] = {n: cpu.share(n, t_run, t_end) for n in names}
    if mode == "realtime":
        lat = extras["cmd_latency"][1:]
        got = lat[np.isfinite(lat)]
        steps = meta["ticks"] - 1
        row.update({
            "on_time": meta["on_time"], "missing": meta["missing"], "late": meta["late"],
            "overruns": meta["overruns"], "on_time_share": meta["on_time"] / steps,
            "within_1ms": meta["within_1ms"], "commands_received": meta["commands_received"],
            "latency_p50_ms": 1e3 * float(np.median(got)) if got.size else None,
            "latency_p99_ms": 1e3 * float(np.percentile(got, 99)) if got.size else None,
            "latency_max_ms": 1e3 * float(np.max(got)) if got.size else None,
        })
    return row


def run_recorded(case: str, controller: str, mode: str, processes: str, duration: float,
                 work: Path, engine: str = "builtin") -> dict:
    """run_case (what uam-case runs: recorder first, readiness barrier), CPU sampled."""
    from uam_control.tools.launcher import RunError, run_case
    tag = f"{mode}_{processes}_rec"
    out = work / tag
    domain = next_domain()
    error = None
    t_launch = time.time()
    with CpuSampler() as cpu:
        try:
            res = run_case(case=case, controller=controller, mode=mode, processes=processes,
                           out=out, duration=duration, domain_id=domain, engine=engine,
                           env=ros_env(domain, out / "ros_log"), progress=False)
        except RunError as exc:    # e.g. the recorder lost messages: still measured below
            res, error = None, str(exc)
    run_dir = out / f"{case}_{controller}"
    main = "composed" if processes == "composed" else "plant"
    err = (run_dir / "logs" / f"{main}.err").read_text(errors="replace")
    t_tick0, t_run, t_end = plant_window(err)
    row = {"variant": tag, "mode": mode, "processes": processes, "recorder": True,
           "engine": engine, "error": error,
           "startup_s": (t_run - t_launch) if t_run else None}
    names = sorted(cpu.samples)
    if t_run and t_end:
        row["cpu_share"] = {n: cpu.share(n, t_run, t_end) for n in names}
        row["run_window_s"] = t_end - t_run
    row["cpu_total_s"] = {n: cpu.total(n) for n in names}
    if res is not None:
        run = res["meta"]
        published, recorded = res["published"], res["recorded"]
    else:
        # the error names published/recorded counts; re-read them from the logs and the file
        from uam_control.tools.analyze import load_session
        from uam_control.tools.launcher import published_counts
        published = published_counts(sorted((run_dir / "logs").glob("*.end.json")))
        try:
            a = load_session(run_dir / "session.mcap")
            run, recorded = a.run, a.counts
        except Exception as exc:  # noqa: BLE001
            run, recorded = {}, {}
            row["error"] += f"; recording unreadable: {exc}"
    lost = {t: n - recorded.get(t, 0) for t, n in published.items()}
    row.update({"speed": run.get("speed"), "wall_time": run.get("wall_time"),
                "sim_time": run.get("sim_time"), "published": published, "recorded": recorded,
                "lost": lost, "lost_total": int(sum(max(v, 0) for v in lost.values())),
                "published_total": int(sum(published.values()))})
    if mode == "realtime":
        from uam_control.config import load_config
        steps = round(run.get("sim_time", duration) / load_config().simulation.dt)
        row.update({k: run.get(k) for k in ("on_time", "missing", "late", "overruns", "within_1ms")})
        row["on_time_share"] = run["on_time"] / steps if run.get("on_time") is not None and steps else None
        for k in ("latency_p50", "latency_p99"):
            row[k + "_ms"] = 1e3 * run[k] if run.get(k) is not None else None
    return row


def run_startup(case: str, controller: str, processes: str, work: Path, timeout: float) -> dict:
    """``uam-case`` as a command: wall time from its start to the plant's first tick."""
    out = work / f"startup_{processes}"
    domain = next_domain()
    env = ros_env(domain, out / "ros_log")
    exe = VENV / "bin" / "uam-case"
    argv = [str(exe)] if exe.is_file() else [sys.executable, "-m", "uam_control.tools.launcher"]
    argv += ["--case", case, "--controller", controller, "--processes", processes,
             "--duration", "0.5", "--out", str(out), "--domain-id", str(domain)]
    procs = {}
    t0 = time.time()
    try:
        procs["uam-case"] = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL,
                                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                             start_new_session=True)
        _, stderr = procs["uam-case"].communicate(timeout=timeout)
        t_done = time.time()
        rc = procs["uam-case"].returncode
    finally:
        stop_pids(procs)
    main = "composed" if processes == "composed" else "plant"
    log = out / f"{case}_{controller}" / "logs" / f"{main}.err"
    t_tick0, t_run, _ = plant_window(log.read_text(errors="replace") if log.is_file() else "")
    rec_err = out / f"{case}_{controller}" / "logs" / "recorder.err"
    t_rec = None
    if rec_err.is_file():
        for m in _LOGLINE.finditer(rec_err.read_text(errors="replace")):
            if "recording to" in m.group(3):
                t_rec = float(m.group(1))
                break
    if rc != 0:
        raise RuntimeError(f"uam-case ({processes}) exited {rc}: {stderr.decode(errors='replace')[-500:]}")
    return {"variant": f"startup_{processes}", "processes": processes,
            "to_recorder_ready_s": (t_rec - t0) if t_rec else None,
            "to_first_tick_s": (t_tick0 - t0) if t_tick0 else None,
            "to_running_s": (t_run - t0) if t_run else None, "uam_case_total_s": t_done - t0}


# ----------------------------------------------------------------------------- side by side

#: The code before issue 12, measured side by side with this tree in one run.
BASELINE_COMMIT = "e3e0e76"


def extract_tree(commit: str, where: Path) -> Path:
    """``git archive`` of ``commit`` (of this repository) unpacked into ``where``: the code
    to compare with, run from its own tree (PYTHONPATH) with this venv."""
    where.mkdir(parents=True, exist_ok=True)
    arch = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True,
                          capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(where)], input=arch, check=True)
    return where


def tree_env(tree: Path, domain: int, log_dir: Path) -> dict:
    """:func:`ros_env` with ``tree`` first on PYTHONPATH (its nodes, launcher and recorder)."""
    e = ros_env(domain, log_dir)
    e["PYTHONPATH"] = os.pathsep.join([str(tree)] + [p for p in e["PYTHONPATH"].split(os.pathsep)
                                                     if p and p not in (str(ROOT), str(tree))])
    return e


def _stamp_tick(data: bytes, dt_ns: int) -> int:
    """Tick of a CDR message whose first field is a std_msgs/Header (after the 4-byte
    encapsulation header: stamp.sec int32, stamp.nanosec uint32)."""
    import struct
    sec, nsec = struct.unpack_from("<iI", data, 4)
    return (sec * 1_000_000_000 + nsec) // dt_ns


def recording_figures(path: Path, dt: float) -> dict:
    """Timing of a run from its recording alone: the publication times (``publish_time``,
    system clock: the DDS source timestamps, or in a composed run's tick bundle the
    in-process publications', uam_control.ros.bundle) of /joint_states k and
    /effort_command k, not the stack's own counters.

    speed: simulated time of ticks 1..N-1 over the wall time between the publications of
    /joint_states 1 and N-1; within_1ms: share of ticks 1..N-1 whose command was published
    within 1 ms of their joint states (a tick without a command is not); latency p50/p99 of
    those present; t_first_tick: publish time (epoch s) of /joint_states 0."""
    from uam_control import mcap_io
    dt_ns = int(round(dt * 1e9))
    js: dict[int, int] = {}
    cmd: dict[int, int] = {}
    for m in mcap_io.RecordingReader(path).messages(["/joint_states", "/effort_command"]):
        k = _stamp_tick(m.data, dt_ns)
        d = js if m.topic == "/joint_states" else cmd
        if k not in d:                 # a re-send counts from the first
            d[k] = m.publish_time
    if len(js) < 3:
        return {"error": f"{path}: {len(js)} joint states recorded"}
    n = max(js) + 1
    wall = (js[n - 1] - js[1]) * 1e-9
    lat = np.array([(cmd[k] - js[k]) * 1e-9 for k in range(1, n) if k in cmd and k in js])
    return {"speed": (n - 2) * dt / wall if wall > 0 else None,
            "within_1ms": float(np.sum(lat <= 1e-3)) / (n - 1),
            "latency_p50_ms": 1e3 * float(np.median(lat)) if lat.size else None,
            "latency_p99_ms": 1e3 * float(np.percentile(lat, 99)) if lat.size else None,
            "ticks": n, "commands": int(len(cmd)), "t_first_tick": js[0] * 1e-9}


def sbs_nodes(tree: Path, mode: str, processes: str, T: float, work: Path, timeout: float,
              engine: str = "builtin") -> dict:
    """The nodes of ``tree`` started here (no recorder), the plant writing its log."""
    from uam_control.ros.runlog import load_run_log
    d = work / f"{mode}_{processes}_norec"
    d.mkdir(parents=True, exist_ok=True)
    npz = d / "run.npz"
    env = tree_env(tree, next_domain(), d / "ros_log")
    names = ["composed"] if processes == "composed" else ["planner", "observer", "controller", "plant"]
    files = [tree / "config" / "uam.yaml", tree / "config" / "profile_tuned.yaml"]
    args = [a for f in files for a in ("--params-file", str(f))]
    # A tree with end records: the plant's gives the figures, and no log is written (a log
    # needs /controller_state, which nothing else here reads). Before them: the plant's log.
    records = (tree / "uam_control" / "ros" / "interface.py").is_file()
    for k, v in (("use_sim_time", "true"), ("case", "case2"), ("controller.algorithm", "fontsm_dob"),
                 ("mode", mode), ("duration", repr(float(T)))) + (() if records else (("log_npz", str(npz)),)) \
            + ((("engine", engine),) if engine != "builtin" else ()):
        args += ["-p", f"{k}:={v}"]
    procs: dict[str, subprocess.Popen] = {}
    main = names[-1]
    try:
        with CpuSampler() as cpu:
            for n in names:
                with open(d / f"{n}.err", "wb") as fe:
                    # cwd: the tree (``python -m`` puts the working directory first on sys.path)
                    own = ["-p", f"end_record:={d / (n + '.end.json')}"] if records else []
                    procs[n] = subprocess.Popen([sys.executable, "-m", MODULES[n], "--ros-args", *args, *own],
                                                env=env, stdin=subprocess.DEVNULL, cwd=str(tree),
                                                stdout=subprocess.DEVNULL, stderr=fe,
                                                start_new_session=True)
            rc = wait_main(procs, main, timeout)
    finally:
        stop_pids(procs)
    if records:
        from uam_control.ros.interface import read_end_record
        rec = read_end_record(d / f"{main}.end.json")
        meta = next((n.get("run") for n in (rec or {}).get("nodes", ()) if n.get("node") == "plant"), None)
    else:
        meta = load_run_log(npz)[2] if npz.is_file() else None
    if rc != 0 or not meta:
        err = (d / f"{main}.err").read_text(errors="replace")
        raise RuntimeError(f"{main} exited {rc}: {err.strip().splitlines()[-3:]}")
    t_run, t_end = plant_window((d / f"{main}.err").read_text(errors="replace"))[1:]
    # CPU time per tick of each process over the running part (less noisy than wall time
    # on a shared machine: what the stack costs, not what it got)
    per_tick = {n: 1e3 * cpu.share(n, t_run, t_end) * (t_end - t_run) / (meta["ticks"] - 1)
                for n in names} if t_run and t_end else {}
    return {"cpu_ms_per_tick": per_tick,
            "speed": meta["speed"], "within_1ms": meta.get("within_1ms") if mode == "realtime" else None,
            "latency_p50_ms": 1e3 * meta["latency_p50"] if mode == "realtime" else None,
            "source": "plant log"}


def sbs_case(tree: Path, mode: str, processes: str, T: float, work: Path, timeout: float,
             listen: bool = False, engine: str = "builtin") -> dict:
    """``uam-case`` of ``tree`` as a command (recorder first, readiness barrier, one case),
    figures from its recording; ``listen``: an outside listener on /joint_states
    (bench/listener.py, as ``ros2 topic hz``) running from before the start to the end."""
    out = work / f"{mode}_{processes}_rec{'_hz' if listen else ''}"
    domain = next_domain()
    env = tree_env(tree, domain, out / "ros_log")
    argv = [sys.executable, "-m", "uam_control.tools.launcher", "--case", "case2", "--controller",
            "fontsm_dob", "--mode", mode, "--processes", processes, "--duration", repr(float(T)),
            "--out", str(out), "--domain-id", str(domain), "--no-plots", "--quiet"] \
        + (["--engine", engine] if engine != "builtin" else [])
    procs: dict[str, subprocess.Popen] = {}
    hz_file = out / "listener.json"
    out.mkdir(parents=True, exist_ok=True)
    try:
        if listen:
            # uam-case makes its partition's profile after the listener has started: give the
            # run and the listener one profile of that kind instead (uam-case takes a profile
            # from the environment as it is; both trees the same)
            from uam_control.ros.interface import run_partition
            from uam_control.tools.launcher import FASTDDS_PROFILES_VARIABLE, fastdds_profile
            xml = out / "fastdds_listen.xml"
            xml.write_text(fastdds_profile(run_partition(f"{domain:04x}")))
            env[FASTDDS_PROFILES_VARIABLE] = str(xml)
            lenv = tree_env(ROOT, domain, out / "ros_log")
            lenv[FASTDDS_PROFILES_VARIABLE] = str(xml)
            procs["listener"] = subprocess.Popen(
                [sys.executable, str(ROOT / "bench" / "listener.py"), "/joint_states", str(hz_file)],
                env=lenv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                start_new_session=True)
            procs["listener"].stdout.readline()     # 'listening'
        t_launch = time.time()
        procs["uam-case"] = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, cwd=str(tree),
                                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                             start_new_session=True)
        _, stderr = procs["uam-case"].communicate(timeout=timeout)
        rc = procs["uam-case"].returncode
        if listen:
            procs["listener"].send_signal(signal.SIGINT)
            procs["listener"].wait(10)
    finally:
        stop_pids(procs)
    rec = out / "case2_fontsm_dob" / "session.mcap"
    if not rec.is_file():
        raise RuntimeError(f"uam-case exited {rc}, no recording: {stderr.decode(errors='replace')[-400:]}")
    from uam_control.config import load_config
    row = recording_figures(rec, load_config().simulation.dt)
    row["source"] = "recording"
    row["uam_case_exit"] = rc
    if rc != 0:
        row["error"] = stderr.decode(errors="replace").strip().splitlines()[-1:]
    if row.get("t_first_tick"):
        row["startup_s"] = row["t_first_tick"] - t_launch
    if listen and hz_file.is_file():
        row["listener"] = json.loads(hz_file.read_text())
    return row


#: figure key -> (label, runner, mode, processes, extra)
SBS_FIGURES = {
    "ls_sep": ("lockstep, separate, no recorder: x real time", "nodes", "lockstep", "separate", {}),
    "ls_sep_rec": ("lockstep, separate, recorded: x real time", "case", "lockstep", "separate", {}),
    "rt_sep": ("realtime, separate, no recorder: within 1 ms at x", "nodes", "realtime", "separate", {}),
    "rt_sep_rec": ("realtime, separate, recorded: within 1 ms at x", "case", "realtime", "separate", {}),
    "rt_comp_rec": ("realtime, composed, recorded: within 1 ms at x", "case", "realtime", "composed", {}),
    "rt_comp_rec_hz": ("realtime, composed, recorded, outside listener on /joint_states: Hz",
                       "case", "realtime", "composed", {"listen": True}),
}


def side_by_side(trees: dict, T: float, repeats: int, work: Path, timeout: float,
                 only: list | None = None, engine: str = "builtin") -> dict:
    """Every figure of issue 12's table for each tree, ``repeats`` times, the trees
    alternating within a repeat (first one, then the other; the order flips every repeat) so
    that both see the same load. Returns {figure: {tree: [row, ...]}}."""
    res: dict = {f: {t: [] for t in trees} for f in SBS_FIGURES}
    res["loads"] = []
    for rep in range(repeats):
        res["loads"].append(os.getloadavg())
        for fig, (label, runner, mode, processes, extra) in SBS_FIGURES.items():
            if only and fig not in only:
                continue
            order = list(trees) if rep % 2 == 0 else list(trees)[::-1]
            for t in order:
                d = work / f"sbs{rep}_{t}_{fig}"
                print(f"  [{rep + 1}/{repeats}] {t}: {label} ...", flush=True)
                try:
                    if runner == "nodes":
                        row = sbs_nodes(trees[t], mode, processes, T, d, timeout, engine)
                    else:
                        row = sbs_case(trees[t], mode, processes, T, d, timeout, **extra,
                                       engine=engine)
                except Exception as exc:  # noqa: BLE001 - report and go on
                    row = {"error": f"{type(exc).__name__}: {exc}"}
                    print(f"    FAILED: {row['error']}", flush=True)
                row["load"] = os.getloadavg()[0]
                res[fig][t].append(row)
        if not only or "floor" in only:
            # the floor rclpy sets, in the same session: bench/floor_chain.py
            import floor_chain
            for mode in ("lockstep", "realtime"):
                print(f"  [{rep + 1}/{repeats}] floor: bare 3-process chain, {mode} ...", flush=True)
                try:
                    row = floor_chain.run(mode, ticks=int(round(T * 1000)), domain=next_domain())
                except Exception as exc:  # noqa: BLE001
                    row = {"error": f"{type(exc).__name__}: {exc}"}
                row["load"] = os.getloadavg()[0]
                res.setdefault("floor_" + mode, []).append(row)
    return res


def _rng(vals, f="{:.2f}"):
    vals = [v for v in vals if v is not None]
    if not vals:
        return "-"
    lo, hi = min(vals), max(vals)
    return f.format(lo) if f.format(lo) == f.format(hi) else f"{f.format(lo)}-{f.format(hi)}"


def sbs_table(res: dict, trees: dict) -> list[str]:
    """The issue's target table, one column per tree: ranges over the repeats."""
    names = list(trees)
    lines = ["| figure | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    pct = "{:.1%}"
    for fig, (label, *_rest) in SBS_FIGURES.items():
        cells = []
        for t in names:
            rows = [r for r in res[fig][t] if "error" not in r or r.get("speed") is not None]
            if not rows:
                cells.append("failed" if res[fig][t] else "-")
                continue
            if fig.startswith("ls_"):
                cells.append(_rng([r.get("speed") for r in rows]))
            elif fig.endswith("_hz"):
                hz = [(r.get("listener") or {}).get("rate_hz") for r in rows]
                cells.append(f"{_rng(hz, '{:.0f}')} Hz ({_rng([r.get('within_1ms') for r in rows], pct)} "
                             f"at {_rng([r.get('speed') for r in rows])}x)")
            else:
                cells.append(f"{_rng([r.get('within_1ms') for r in rows], pct)} at "
                             f"{_rng([r.get('speed') for r in rows])}x")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    fl, fr = res.get("floor_lockstep", []), res.get("floor_realtime", [])
    if fl or fr:
        cell = (f"lockstep {_rng([r.get('ticks_per_s') for r in fl], '{:.0f}')} ticks/s; realtime "
                f"{_rng([r.get('within_1ms') for r in fr], pct)} within 1 ms at "
                f"{_rng([r.get('ticks_per_s') and r['ticks_per_s'] / 1000 for r in fr])}x")
        lines.append("| floor: bare 3-process rclpy chain, no math (bench/floor_chain.py), same session | "
                     + " | ".join([cell] * len(names)) + " |")
    for label, fig in (("lockstep, separate: CPU ms per tick, all processes", "ls_sep"),
                       ("realtime, separate: CPU ms per tick, all processes", "rt_sep")):
        cells = [_rng([sum(r["cpu_ms_per_tick"].values()) if r.get("cpu_ms_per_tick") else None
                       for r in res[fig][t]], "{:.3f}") for t in names]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    for label, fig in (("start-up, uam-case to first tick (separate), s", "ls_sep_rec"),
                       ("start-up, uam-case to first tick (composed), s", "rt_comp_rec")):
        cells = [_rng([r.get("startup_s") for r in res[fig][t]]) for t in names]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def composed_has_dds_flag() -> bool:
    """Whether the composed process has ``--no-intra-process`` (in-process hand-over)."""
    try:
        return "--no-intra-process" in (ROOT / "uam_control" / "ros" / "composed.py").read_text()
    except OSError:
        return False


def _fmt(v, f="{:.2f}"):
    return "-" if v is None else f.format(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="case2")
    ap.add_argument("--controller", default="fontsm_dob")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--only", default="targets,lockstep,realtime,startup",
                    help="comma-separated subset of targets (issue 12's table, side by side with "
                         "--against), lockstep, realtime, startup (this tree only)")
    ap.add_argument("--against", default=BASELINE_COMMIT, metavar="COMMIT",
                    help=f"the code to compare with in the targets table (default {BASELINE_COMMIT}, "
                         "before issue 12); 'none': this tree only")
    ap.add_argument("--repeats", type=int, default=2, help="runs of each target figure per tree")
    ap.add_argument("--figures", default="", help="comma-separated subset of the target figures: "
                    + ", ".join(SBS_FIGURES))
    ap.add_argument("--engine", default="builtin",
                    help="the plant's dynamics in the lockstep and realtime variants: builtin "
                         "(default), mujoco or uam (the whole aircraft, which adds /odometry and "
                         "/imu), or several, comma-separated, taken in turn in each round")
    ap.add_argument("--rounds", type=int, default=1,
                    help="rounds of the lockstep and realtime variants (each engine once a round)")
    ap.add_argument("--keep", action="store_true", help="keep the run folders (printed)")
    ap.add_argument("--json", type=Path, default=ROOT / "results" / "bench" / "stack.json")
    args = ap.parse_args(argv)
    parts = set(args.only.split(","))
    engines = [e for e in args.engine.split(",") if e]
    from uam_sim import ENGINES
    bad = [e for e in engines if e not in ENGINES]
    if bad or not engines:
        ap.error(f"--engine {args.engine!r}: each must be one of {', '.join(ENGINES)}")
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    if "targets" in parts and len(engines) > 1:
        ap.error("the targets (side by side) take one --engine")
    mach = machine()
    print(f"machine: {mach['cpu']}, {mach['cores']} cores, load average {mach['loadavg_at_start']}")
    print(f"{args.case} {args.controller}, {args.duration:g} s per run, engine {', '.join(engines)}, "
          f"{args.rounds} round(s)")
    work = Path(tempfile.mkdtemp(prefix="uam_bench_stack_"))
    timeout = 60.0 + 40.0 * args.duration
    rows, errors = [], []

    def attempt(label, fn, *a):
        print(f"  running {label} ...", flush=True)
        try:
            r = fn(*a)
            rows.append(r)
            return r
        except Exception as exc:  # noqa: BLE001 - report and go on with the other variants
            errors.append(f"{label}: {exc}")
            print(f"  {label} FAILED: {exc}", flush=True)

    c, k, T = args.case, args.controller, args.duration
    sbs = None
    try:
        if "targets" in parts:
            trees = {}
            if args.against != "none":
                trees[f"before ({args.against})"] = extract_tree(args.against, work / "baseline")
            trees["this tree"] = ROOT
            print(f"issue 12 targets, side by side: {', '.join(trees)}; {args.repeats} repeats", flush=True)
            res = side_by_side(trees, T, args.repeats, work, timeout,
                               [f for f in args.figures.split(",") if f] or None, engines[0])
            sbs = {"trees": {t: str(p) for t, p in trees.items()}, "results": res,
                   "table": sbs_table(res, trees), "engine": engines[0]}
        for rnd in range(args.rounds):
            for e in engines:
                for mode in ("lockstep", "realtime"):
                    if mode not in parts:
                        continue
                    n0 = len(rows)
                    for p in ("separate", "composed"):
                        attempt(f"{mode} {p}", run_own, c, k, mode, p, T, work, timeout, False, e)
                        attempt(f"{mode} {p} recorded", run_recorded, c, k, mode, p, T, work, e)
                    if composed_has_dds_flag():
                        attempt(f"{mode} composed, all over DDS", run_own, c, k, mode, "composed",
                                T, work, timeout, True, e)
                    for r in rows[n0:]:
                        r["round"] = rnd
        if "startup" in parts:
            for p in ("separate", "composed"):
                attempt(f"start-up {p}", run_startup, c, k, p, work, timeout)
    finally:
        if args.keep:
            print(f"run folders kept in {work}")
        else:
            subprocess.run(["rm", "-rf", str(work)], check=False)

    print(f"\n{'variant':28s} {'engine':>7s} {'x real time':>11s} {'on time':>8s} {'<=1 ms':>7s} {'p50 ms':>7s} "
          f"{'p99 ms':>7s} {'max ms':>7s} {'lost':>6s} {'recorder CPU':>12s}")
    for r in rows:
        if r["variant"].startswith("startup"):
            continue
        rc = (r.get("cpu_share") or {}).get("recorder")
        print(f"{r['variant']:28s} {r.get('engine', '-'):>7s} {_fmt(r.get('speed')):>11s} {_fmt(r.get('on_time_share'), '{:.1%}'):>8s} "
              f"{_fmt(r.get('within_1ms'), '{:.1%}'):>7s} {_fmt(r.get('latency_p50_ms')):>7s} "
              f"{_fmt(r.get('latency_p99_ms')):>7s} {_fmt(r.get('latency_max_ms')):>7s} "
              f"{_fmt(r.get('lost_total'), '{:d}'):>6s} {_fmt(rc, '{:.0%}'):>12s}")
    for r in rows:
        if r["variant"].startswith("startup"):
            print(f"{r['variant']:24s} uam-case -> recorder ready {_fmt(r['to_recorder_ready_s'])} s, "
                  f"-> tick 0 {_fmt(r['to_first_tick_s'])} s, -> running {_fmt(r['to_running_s'])} s "
                  f"(whole 0.5 s run {_fmt(r['uam_case_total_s'])} s)")
    for r in rows:
        if r.get("cpu_share"):
            print(f"  CPU share during the run, {r['variant']}: "
                  + ", ".join(f"{n} {_fmt(v, '{:.0%}')}" for n, v in r["cpu_share"].items()))
        if r.get("error"):
            print(f"  note, {r['variant']}: {r['error'].splitlines()[0]}")
    for e in errors:
        print(f"  FAILED {e}")
    if sbs:
        print("\nissue 12 targets (ranges over the repeats; recorded runs: from the recordings' DDS "
              "source timestamps; others: the plant's log):")
        print("\n".join(sbs["table"]))
    write_json(args.json, {"bench": "stack", "machine": mach, "case": c, "controller": k,
                           "engines": engines, "rounds": args.rounds,
                           "duration": T, "targets": TARGETS, "rows": rows, "errors": errors,
                           "side_by_side": sbs})
    return 1 if errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
