"""Shared helpers of the bench/ scripts: the machine's description and the JSON output.

Not a benchmark itself (``make bench`` runs the scripts named in the Makefile).
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results" / "bench"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _mem_total_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 2 ** 20, 1)
    except OSError:
        pass
    return None


def _version(mod: str) -> str | None:
    try:
        from importlib.metadata import version
        return version(mod)
    except Exception:  # noqa: BLE001
        return None


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "") if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def machine() -> dict:
    """CPU model, cores, RAM, OS, Python, numpy/rclpy versions, load average and date."""
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {
        "cpu": _cpu_model(), "cores": os.cpu_count(),
        "cores_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "ram_gib": _mem_total_gib(), "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(), "numpy": _version("numpy"),
        "scipy": _version("scipy"), "rclpy": _version("rclpy"),
        "loadavg_at_start": load, "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "git_commit": _git_commit(),
    }


def write_json(path: Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
    print(f"wrote {path}")


def local_ros_env() -> dict:
    """This environment for ROS processes kept on this machine: discovery LOCALHOST unless
    set, a domain id of this process's own unless set, no static peers."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    env.pop("ROS_STATIC_PEERS", None)
    return env


class CpuHogs:
    """``with CpuHogs(n):`` n CPU-bound processes beside the block, killed by pid after it."""

    def __init__(self, n: int):
        self.n = n
        self.procs: list = []

    def __enter__(self):
        import sys
        self.procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                      for _ in range(self.n)]
        return self

    def stop(self) -> None:
        """Kill them now (again at the block's end: a no-op)."""
        for p in self.procs:
            p.kill()
            p.wait()
        self.procs = []

    def __exit__(self, *exc):
        self.stop()
        return False
