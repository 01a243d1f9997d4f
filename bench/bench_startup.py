#!/usr/bin/env python3
"""Start-up of each node of a run, side by side with older codes of this repository.

    python bench/bench_startup.py [--against e3e0e76,97fd44f] [--repeats 5]
        [--processes separate,composed] [--only run,join] [--json results/bench/startup.json]

Runs ``uam-case --case case2 --controller fontsm_dob --duration 0.5`` (lockstep, recorded, no
plots) of every tree in turn, alternating, ``--repeats`` times each, and measures, per node:

* **ready**: seconds from the start of the node's process (its start time in /proc, read
  while it runs) to its ``ready`` log line, the moment it may take tick 0: imports,
  rclpy.init, parameters, topics, its core (the kernels), discovery and matching with its
  peers and the recorder, the readiness settle;
* and for the whole run, from ``uam-case``'s start to the plant's ``publishing tick 0``.

Then (``join``), per node: the node started alone into a run whose other nodes and recorder
are up and waiting, with the arguments and environment ``uam-case`` gave it (read from /proc
in a first run): process start to ``ready``, as when a node is restarted by hand. Here the
machine is otherwise idle while it starts, so what it loads beside discovery is hidden; in
the whole run above, five processes start on the cores at once.

``--against``: commits extracted with ``git archive`` and run from their own tree with this
venv (as bench/bench_stack.py does; e3e0e76 is the code before the compiled core). Each tree
is run once before the measured runs (its kernels compiled into its own cache; that run is
not counted). Not a test: figures go to the JSON file, with the machine, commit and load.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
from bench_stack import _LOGLINE, extract_tree, plant_window, stop_pids, tree_env  # noqa: E402
from benchlib import machine, write_json  # noqa: E402

NODES = ("planner", "observer", "controller", "plant")
CLK_TCK = os.sysconf("SC_CLK_TCK")
_STARTED = re.compile(r"started (\w+) \(pid (\d+)\)")
#: ROS domains taken in turn (a run's processes are all gone before the next run starts;
#: more runs than domains reuse them)
_DOMAINS = itertools.cycle(range(160, 230))


def next_domain() -> int:
    return next(_DOMAINS)


def _start_epoch(pid: int) -> float | None:
    """Epoch time (s) at which process ``pid`` started, or None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None
    boot = time.time() - time.clock_gettime(time.CLOCK_BOOTTIME)
    return boot + ticks / CLK_TCK


def one_run(tree: Path, processes: str, work: Path, timeout: float = 120.0, keep: Path | None = None) -> dict:
    out = keep or work / f"run_{time.monotonic_ns()}"
    domain = next_domain()
    env = tree_env(tree, domain, out / "ros_log")
    argv = [sys.executable, "-m", "uam_control.tools.launcher", "--case", "case2", "--controller",
            "fontsm_dob", "--processes", processes, "--duration", "0.5", "--out", str(out),
            "--domain-id", str(domain), "--no-plots"]
    started: dict[str, float | None] = {}
    commands: dict[str, tuple | None] = {}
    pids: dict[int, str] = {}
    procs = {}
    t0 = time.time()
    try:
        p = procs["uam-case"] = subprocess.Popen(argv, env=env, cwd=str(tree), stdin=subprocess.DEVNULL,
                                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                                 text=True, start_new_session=True)
        err_lines: list[str] = []

        def read():
            for line in p.stderr:
                err_lines.append(line)
                m = _STARTED.search(line)
                if m:
                    pid = int(m.group(2))
                    pids[pid] = m.group(1)
                    started[m.group(1)] = _start_epoch(pid)
                    if keep is not None:
                        commands[m.group(1)] = _command_of(pid)
        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        rc = p.wait(timeout)
        reader.join(5)
    finally:
        stop_pids(procs)
    if rc != 0:
        raise RuntimeError(f"uam-case exited {rc}: {''.join(err_lines[-5:])}")
    ready: dict[str, float] = {}
    for f in (out / "ros_log").glob("*.log"):
        for m in _LOGLINE.finditer(f.read_text(errors="replace")):
            if m.group(3).startswith("ready") and m.group(2) in NODES:
                ready.setdefault(m.group(2), float(m.group(1)))
    main = "composed" if processes == "composed" else "plant"
    t_tick0 = plant_window((out / "case2_fontsm_dob" / "logs" / f"{main}.err").read_text(errors="replace"))[0]
    row = {"to_first_tick_s": (t_tick0 - t0) if t_tick0 else None, "ready_s": {}}
    for n in NODES:
        proc = "composed" if processes == "composed" else n
        if started.get(proc) is not None and n in ready:
            row["ready_s"][n] = ready[n] - started[proc]
    if keep is None:
        subprocess.run(["rm", "-rf", str(out)], check=False)
    else:
        (keep / "procs.json").write_text(json.dumps(commands))
    return row


def _command_of(pid: int) -> tuple | None:
    """(argv, environment) of a running process, from /proc: exactly what it was started with
    (a tree's commands.txt is not shell-quoted in older codes)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = [a.decode() for a in f.read().split(b"\0") if a]
        with open(f"/proc/{pid}/environ", "rb") as f:
            env = dict(kv.decode().split("=", 1) for kv in f.read().split(b"\0") if b"=" in kv)
    except OSError:
        return None
    return argv, env


def _ready_line(log_dir: Path, pid: int) -> float | None:
    for f in log_dir.glob(f"*_{pid}_*.log"):
        for m in _LOGLINE.finditer(f.read_text(errors="replace")):
            if m.group(3).startswith("ready"):
                return float(m.group(1))
    return None


def join_run(tree: Path, node: str, work: Path, settle: float = 6.0, timeout: float = 60.0) -> float:
    """One node started alone into a run whose other nodes and recorder are up and waiting
    (as a node restarted by hand, ``ros2 run``, joins): seconds from its process's start to
    its ``ready``. The commands are those ``uam-case`` ran for the same case (commands.txt
    of a first run of the tree)."""
    base = work / f"cmds_{tree.name}"
    if not (base / "procs.json").is_file():
        one_run(tree, "separate", work, keep=base)
    cmds = json.loads((base / "procs.json").read_text())
    out = work / f"join_{node}_{time.monotonic_ns()}"
    out.mkdir(parents=True)
    domain = str(next_domain())
    procs = {}

    def start(name):
        argv, env = cmds[name]
        env = dict(env, ROS_DOMAIN_ID=domain, ROS_LOG_DIR=str(out / "ros_log"))
        argv = [re.sub(r"^output:=.*", f"output:={out / 'session.mcap'}", a) for a in argv]
        argv = [re.sub(r"^end_record:=.*", f"end_record:={out / (name + '.end.json')}", a) for a in argv]
        argv = [re.sub(r"^log_npz:=.*", f"log_npz:={out / 'run.npz'}", a) for a in argv]
        with open(out / f"{name}.err", "wb") as fe:
            procs[name] = subprocess.Popen(argv, env=env, cwd=str(tree), stdin=subprocess.DEVNULL,
                                           stdout=subprocess.DEVNULL, stderr=fe, start_new_session=True)
    try:
        for name in cmds:
            if name != node:
                start(name)
        time.sleep(settle)       # the others up, matched with each other, waiting
        start(node)
        pid = procs[node].pid
        t_start = None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            t_start = t_start or _start_epoch(pid)
            t_ready = _ready_line(out / "ros_log", pid)
            if t_ready is not None:
                break
            if procs[node].poll() is not None:
                raise RuntimeError(f"{node} exited {procs[node].returncode}: "
                                   f"{(out / f'{node}.err').read_text(errors='replace')[-400:]}")
            time.sleep(0.05)
        else:
            raise RuntimeError(f"{node} not ready within {timeout:g} s")
    finally:
        stop_pids(procs)
        subprocess.run(["rm", "-rf", str(out)], check=False)
    return t_ready - t_start


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", default="e3e0e76", help="comma-separated commits to compare with")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--processes", default="separate,composed")
    ap.add_argument("--only", default="run,join", help="run (the whole stack from uam-case), join "
                    "(one node started into a waiting run)")
    ap.add_argument("--json", type=Path, default=ROOT / "results" / "bench" / "startup.json")
    args = ap.parse_args(argv)
    mach = machine()
    print(f"machine: {mach['cpu']}, {mach['cores']} cores, load average {mach['loadavg_at_start']}", flush=True)
    work = Path(tempfile.mkdtemp(prefix="uam_bench_startup_"))
    trees = {c: extract_tree(c, work / c) for c in args.against.split(",") if c}
    trees["this tree"] = ROOT
    parts = set(args.only.split(","))
    kinds = args.processes.split(",") if "run" in parts else []
    res: dict = {t: {k: [] for k in kinds} for t in trees}
    joined: dict = {t: {n: [] for n in NODES} for t in trees} if "join" in parts else {}
    try:
        for t, path in trees.items():
            for k in kinds:
                print(f"  first run of {t} ({k}; compiles its kernels, not counted)", flush=True)
                one_run(path, k, work, timeout=900.0)
        for r in range(args.repeats):
            for k in kinds:
                for t, path in trees.items():
                    row = one_run(path, k, work)
                    res[t][k].append(row)
                    print(f"  repeat {r + 1}/{args.repeats} {k:9s} {t:12s} tick 0 after "
                          f"{row['to_first_tick_s']:.2f} s; ready "
                          + ", ".join(f"{n} {v:.2f}" for n, v in row["ready_s"].items()), flush=True)
        if joined:
            for t, path in trees.items():
                print(f"  first run of {t} (separate; its commands)", flush=True)
                one_run(path, "separate", work, timeout=900.0, keep=work / f"cmds_{path.name}")
        for r in range(args.repeats if joined else 0):
            for n in NODES:
                for t, path in trees.items():
                    v = join_run(path, n, work)
                    joined[t][n].append(v)
                    print(f"  repeat {r + 1}/{args.repeats} {n:10s} joining {t:12s} ready after {v:.2f} s",
                          flush=True)
    finally:
        subprocess.run(["rm", "-rf", str(work)], check=False)

    def med(vals):
        vals = [v for v in vals if v is not None]
        return (statistics.median(vals), min(vals), max(vals)) if vals else None

    print(f"\nstart-up, s: median [min, max] over {args.repeats} runs; node: process start -> ready")
    table = {}
    for k in kinds:
        print(f"\n{k}:")
        print(f"{'':22s}" + "".join(f"{t:>24s}" for t in trees))
        for n in NODES + ("tick 0",):
            cells = []
            for t in trees:
                vals = [row["to_first_tick_s"] for row in res[t][k]] if n == "tick 0" else \
                    [row["ready_s"].get(n) for row in res[t][k]]
                m = med(vals)
                table.setdefault(k, {}).setdefault(n, {})[t] = m
                cells.append("-" if m is None else f"{m[0]:.2f} [{m[1]:.2f}, {m[2]:.2f}]")
            label = "uam-case -> tick 0" if n == "tick 0" else n
            print(f"{label:22s}" + "".join(f"{c:>24s}" for c in cells))
    if joined:
        print(f"\none node started into a waiting run (the others up): process start -> ready, s")
        print(f"{'':22s}" + "".join(f"{t:>24s}" for t in trees))
        for n in NODES:
            cells = []
            for t in trees:
                m = med(joined[t][n])
                table.setdefault("joining", {}).setdefault(n, {})[t] = m
                cells.append(f"{m[0]:.2f} [{m[1]:.2f}, {m[2]:.2f}]")
            print(f"{n:22s}" + "".join(f"{c:>24s}" for c in cells))
    write_json(args.json, {"bench": "startup", "machine": mach, "repeats": args.repeats,
                           "trees": {t: str(p) for t, p in trees.items()}, "runs": res,
                           "joining": joined, "table": table})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
