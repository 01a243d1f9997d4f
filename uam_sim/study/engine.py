"""The study engine: a study's runs, their cache, their execution on Dask (or serially), the rows.

The run specs, their cache keys and file, the Dask execution and the progress are described
for users in :mod:`uam_sim.study.cli` (``uam-study --help``); this module is their code.
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from uam_control.config import PROFILES, flatten, to_dict
from uam_sim.batch import STATUS_FAILED, STATUS_OK, RunSpec, run_many, run_one
from uam_sim.study.spec import Scenario, Study, StudyError, load_profile

#: Format version of a cache line; part of every key.
CACHE_FORMAT = 1

#: Modules whose source decides a run's numbers (the code version hashes them): not the
#: study package (uam_sim/study/), the reports, plots, MCAP I/O, ROS or tools.
_CODE_PACKAGES = ("uam_control", "uam_sim")
_CODE_EXCLUDE = {"report.py", "plots.py", "mcap_io.py", "stop.py"}
_CODE_EXCLUDE_DIRS = {("uam_sim", "study")}
_CODE_LIBS = ("numpy", "scipy", "numba", "llvmlite")


# ----------------------------------------------------------------------------- code version

@lru_cache(maxsize=1)
def code_version() -> str:
    """Hash of the in-process core's sources (uam_control and uam_sim, top level and
    subpackages other than ROS and tools) and of the numeric libraries' versions."""
    h = hashlib.sha256()
    for pkg in _CODE_PACKAGES:
        mod = __import__(pkg)
        root = Path(mod.__file__).resolve().parent
        for p in sorted(root.rglob("*.py")):
            rel = p.relative_to(root)
            if rel.parts[0] in ("ros", "tools") or p.name in _CODE_EXCLUDE \
                    or (pkg, rel.parts[0]) in _CODE_EXCLUDE_DIRS:
                continue
            h.update(f"{pkg}/{rel.as_posix()}\0".encode())
            h.update(p.read_bytes())
    for lib in _CODE_LIBS:
        try:
            v = importlib.metadata.version(lib)
        except importlib.metadata.PackageNotFoundError:
            v = "-"
        h.update(f"{lib}={v}\0".encode())
    return h.hexdigest()[:16]


# ----------------------------------------------------------------------------- runs

@dataclass(frozen=True)
class Run:
    """One run of a study: its cache key, its scenario and its RunSpec."""

    key: str
    scenario: Scenario
    spec: RunSpec


def _resolved(profile: str, overrides: Mapping[str, Any]) -> dict:
    """The flattened, fully resolved configuration (without the seed)."""
    flat = flatten(to_dict(load_profile(profile, overrides)))
    flat.pop("disturbance.seed")
    return flat


def run_key(spec: RunSpec) -> str:
    blob = json.dumps({"format": CACHE_FORMAT, "code": code_version(), "spec": spec.as_dict()},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def make_runs(profile: str, scenarios: Sequence[Scenario], cases: Sequence[str],
              controllers: Sequence[str], seeds: Sequence[int], duration: float | None) -> list[Run]:
    """Every run of scenarios x cases x controllers x seeds. Each RunSpec carries the whole
    resolved configuration as its overrides (on the shipped 'tuned' profile, which every key
    overrides), so the run needs no file of the machine it runs on."""
    runs = []
    for sc in scenarios:
        flat = _resolved(profile, sc.overrides)
        for case in cases:
            for ctrl in controllers:
                over = dict(flat, **{"case": case, "controller.algorithm": ctrl})
                items = tuple(sorted(over.items()))
                for seed in seeds:
                    spec = RunSpec(case=case, controller=ctrl, seed=int(seed), profile=PROFILES[0],
                                   overrides=items, duration=duration,
                                   engine=getattr(sc, "engine", "builtin"))
                    runs.append(Run(run_key(spec), sc, spec))
    return runs


def study_runs(st: Study, profile: str | None = None) -> list[Run]:
    """Every run of the study (a scenario's own seeds or cases replace the study's)."""
    runs = []
    for sc in st.scenarios:
        runs += make_runs(profile or st.profile, [sc], sc.cases or st.cases, st.controllers,
                          sc.seeds or st.seeds, st.duration)
    return runs


# ----------------------------------------------------------------------------- cache

class Cache:
    """Append-only JSON-lines store of finished runs, keyed by :func:`run_key`.

    One line per run, written with a single ``os.write`` on an ``O_APPEND`` descriptor and
    fsynced per batch; a torn last line (a crash inside the write) is skipped on loading.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.entries: dict[str, dict] = {}
        self.torn = 0
        if self.path.is_file():
            with open(self.path, "rb") as fh:
                for line in fh:
                    try:
                        rec = json.loads(line)
                        self.entries[rec["key"]] = rec["result"]
                    except (ValueError, KeyError, TypeError):
                        self.torn += 1
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        # a torn last line must not glue onto the next record
        if self.path.stat().st_size and not self.path.read_bytes().endswith(b"\n"):
            os.write(self._fd, b"\n")

    def __contains__(self, key: str) -> bool:
        return key in self.entries

    def get(self, key: str) -> dict | None:
        return self.entries.get(key)

    def add(self, items: Iterable[tuple[str, dict]]) -> None:
        wrote = False
        for key, result in items:
            line = json.dumps({"key": key, "result": result}, sort_keys=True,
                              separators=(",", ":")) + "\n"
            os.write(self._fd, line.encode())
            self.entries[key] = result
            wrote = True
        if wrote:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


# ----------------------------------------------------------------------------- execution

def run_batch(specs: Sequence[RunSpec]) -> dict:
    """A Dask task: :func:`uam_sim.batch.run_many` on the specs, here; the worker's code version
    comes back so the driver can refuse results of other code. If ``run_many`` raises (it
    should not: a diverged run is a result), the specs are run one by one and a run that
    raises is a failed run that is not cached (``"cache": False``)."""
    t0 = time.perf_counter()
    try:
        out = run_many(list(specs))
        if len(out) != len(specs):
            raise RuntimeError(f"run_many returned {len(out)} results for {len(specs)} specs")
        for r in out:
            r["cache"] = True
    except Exception:  # noqa: BLE001 - find the run that raises; the others stand
        out = []
        for s in specs:
            try:
                r = run_one(s)
                r["cache"] = True
            except Exception as exc:  # noqa: BLE001 - recorded, never stops the study
                msg = str(exc).splitlines()[0] if str(exc) else ""
                r = {"spec": s.as_dict(), "status": STATUS_FAILED, "metrics": {}, "wall": 0.0,
                     "reason": f"error {type(exc).__name__}: {msg}", "cache": False}
            out.append(r)
    return {"code": code_version(), "results": out, "wall": time.perf_counter() - t0}


class Progress:
    """Runs done / total with rate and ETA on stderr (a line every few seconds, or in place
    on a terminal)."""

    def __init__(self, total: int, label: str, quiet: bool = False, every: float = 5.0):
        self.total, self.label, self.quiet, self.every = total, label, quiet, every
        self.done = self.failed = 0
        self.t0 = time.monotonic()
        self.last = -math.inf
        self.tty = sys.stderr.isatty()

    def update(self, n: int, failed: int = 0, force: bool = False) -> None:
        self.done += n
        self.failed += failed
        now = time.monotonic()
        if self.quiet or not self.total or not (force or self.tty or now - self.last >= self.every):
            return
        self.last = now
        el = now - self.t0
        rate = self.done / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        bar_n = 24
        fill = int(bar_n * self.done / self.total) if self.total else bar_n
        msg = (f"{self.label} [{'#' * fill}{'.' * (bar_n - fill)}] {self.done}/{self.total} runs"
               f" ({self.failed} failed)  {rate * 60:.1f} runs/min  elapsed {_hms(el)}"
               f"  ETA {_hms(eta)}")
        if self.tty:
            print("\r" + msg, end="\n" if force else "", file=sys.stderr, flush=True)
        else:
            print(msg, file=sys.stderr, flush=True)


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "--:--"
    s = int(round(s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


#: Wall time a task aims at when the batch size is automatic (s): long enough that the
#: scheduling cost (about 1-4 ms per task here) is under 1 %, short enough that a killed
#: study loses little (at most one task per worker) and the last tasks balance.
TASK_TARGET_S = 2.0
MAX_BATCH = 256


def next_batch(remaining: int, n_workers: int, run_s: float | None, fixed: int | None) -> int:
    """Runs in the next task: ``fixed`` if the spec gives ``batch``; else 1 until a run time is
    known, then about TASK_TARGET_S of runs, never more than an even share of what remains."""
    if fixed:
        return max(1, min(fixed, remaining))
    if run_s is None:
        return 1
    n = int(TASK_TARGET_S / max(run_s, 1e-6))
    return max(1, min(n, MAX_BATCH, math.ceil(remaining / max(1, 2 * n_workers)), remaining))


class Executor:
    """Where runs execute: ``'serial'`` (this process), ``None``/``'local'`` (a LocalCluster
    on 127.0.0.1, ``workers`` single-threaded processes, its HTTP endpoints on the loopback
    too) or a scheduler address."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None):
        self.scheduler = scheduler or "local"
        self.client = self.cluster = None
        self.n_workers = 1
        if self.scheduler == "serial":
            return
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")   # inherited by the LocalCluster's workers
        import logging

        from dask.distributed import Client, LocalCluster
        if self.scheduler == "local":
            n = workers or os.cpu_count() or 1
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                        host="127.0.0.1",
                                        # no bokeh here, but the scheduler and workers still
                                        # serve /health and /metrics: loopback, any free port
                                        dashboard_address="127.0.0.1:0",
                                        worker_dashboard_address="127.0.0.1:0",
                                        silence_logs=logging.CRITICAL)
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(self.scheduler, timeout="20s")
            except (OSError, TimeoutError, ValueError) as exc:
                msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise StudyError(f"--scheduler {self.scheduler}: cannot connect ({msg})") from None
        self.n_workers = max(1, len(self.client.scheduler_info().get("workers", {})) or 1)
        _warn_numpy_dispatch(self.client)

    def close(self) -> None:
        import logging
        # a heartbeat racing the shutdown logs a harmless CommClosedError: keep it off stderr
        for name in ("distributed", "tornado"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _warn_numpy_dispatch(client) -> None:
    """One warning when numpy runs with its AVX-512 kernels on some worker (an existing
    cluster whose workers imported numpy first): its runs may differ from the published
    ones (uam_control.numpy_dispatch_problem)."""
    import warnings

    import uam_control
    try:
        said = client.run(uam_control.numpy_dispatch_problem)
    except Exception:  # noqa: BLE001 - a check, never the study's failure
        return
    bad = sorted(addr for addr, text in said.items() if text)
    if bad:
        warnings.warn(f"{len(bad)} of {len(said)} workers ({bad[0]}{' ...' if len(bad) > 1 else ''}): "
                      + said[bad[0]], RuntimeWarning, stacklevel=3)


def execute(runs: Sequence[Run], cache: Cache, executor: Executor, *, batch: int | None = None,
            label: str = "study", quiet: bool = False) -> dict:
    """Run what the cache does not hold; returns counts ``{total, cached, computed, failed,
    wall}``. Results are in ``cache`` (and, when not cacheable, in ``cache.entries`` only)."""
    t0 = time.monotonic()
    todo, seen = [], set()
    for r in runs:
        if r.key not in cache and r.key not in seen:
            todo.append(r)
            seen.add(r.key)
    n_cached = len({r.key for r in runs}) - len(todo)
    prog = Progress(len(todo), label, quiet)
    if not quiet:
        print(f"{label}: {len(runs)} runs, {n_cached} in the cache, {len(todo)} to run on "
              f"{executor.n_workers} worker(s) ({executor.scheduler}), "
              f"{'batches of ' + str(batch) if batch else 'automatic batches'}",
              file=sys.stderr, flush=True)
    failed = 0
    mine = code_version()

    def take(group: list[Run], out: dict) -> None:
        nonlocal failed
        if out["code"] != mine:
            raise StudyError(f"a worker runs other code (version {out['code']}, here {mine}): "
                             "install the same uam_impedance on every worker")
        if len(out["results"]) != len(group) or any(
                res["spec"]["seed"] != run.spec.seed or res["spec"]["controller"] != run.spec.controller
                for run, res in zip(group, out["results"])):
            raise StudyError("a task returned results that do not match its runs")
        items, nf = [], 0
        for run, res in zip(group, out["results"]):
            keep = res.pop("cache", True)
            if res["status"] != STATUS_OK:
                nf += 1
            if keep:
                items.append((run.key, res))
            else:
                cache.entries[run.key] = res
        cache.add(items)
        failed += nf
        prog.update(len(group), nf)

    queue = list(reversed(todo))      # pop() from the end: the runs in their order
    timed = [0.0, 0]        # task wall on the workers, runs in those tasks
    sizes: list[int] = []

    def grab() -> list[Run]:
        run_s = timed[0] / timed[1] if timed[1] else None
        n = next_batch(len(queue), executor.n_workers, run_s, batch)
        sizes.append(n)
        return [queue.pop() for _ in range(n)]

    def done(group, out):
        take(group, out)
        timed[0] += out.get("wall", 0.0)
        timed[1] += len(group)

    if executor.client is None:
        while queue:
            g = grab()
            done(g, run_batch([r.spec for r in g]))
    elif queue:
        from dask.distributed import as_completed
        futs: dict = {}
        ac = as_completed()

        def submit():
            g = grab()
            # the task's name is the hash of its runs: equal batches may share a result
            # (they are the same computation), different ones never do
            name = hashlib.sha256("".join(r.key for r in g).encode()).hexdigest()[:24]
            f = executor.client.submit(run_batch, [r.spec for r in g], pure=False,
                                       key=f"uam-study-{name}")
            futs[f] = g
            ac.add(f)

        # two tasks in flight per worker: none idles while this process records a result
        while queue and len(futs) < 2 * executor.n_workers:
            submit()
        for f in ac:
            g = futs.pop(f)
            done(g, f.result())
            while queue and len(futs) < 2 * executor.n_workers:
                submit()
    groups = sizes
    size = max(sizes) if sizes else 0
    prog.update(0, force=not quiet and bool(groups))
    return {"total": len(runs), "cached": n_cached, "computed": len(todo), "failed": failed,
            "tasks": len(groups), "batch": size, "wall": time.monotonic() - t0}


# ----------------------------------------------------------------------------- rows

METRIC_ORDER = ("rmse_x", "rmse_z", "std_x", "std_z", "u_tv_x", "u_tv_z", "fe_peak",
                "fe_err_peak_x", "fe_err_peak_z", "sat_frac")


def rows_of(runs: Sequence[Run], cache: Cache, saturation_failure: float = 1.0) -> list[dict]:
    """One row per run: scenario, group, sweep axes, case, controller, seed, status, reason,
    key, wall and the metrics. A finished run saturated for more than ``saturation_failure``
    of its ticks is failed ("sustained saturation")."""
    rows = []
    for r in runs:
        res = cache.get(r.key)
        if res is None:
            continue
        m = dict(res.get("metrics") or {})
        status, reason = res["status"], res.get("reason", "")
        if status == STATUS_OK and m.get("sat_frac", 0.0) > saturation_failure:
            status = STATUS_FAILED
            reason = (f"sustained saturation: {m['sat_frac']:.1%} of ticks at >= 95 % of the "
                      f"torque limit (> {saturation_failure:.0%})")
        row = {"scenario": r.scenario.name, "group": r.scenario.group,
               **{f"sweep.{a}": lab for a, lab in r.scenario.axes},
               "case": r.spec.case, "controller": r.spec.controller, "seed": r.spec.seed,
               "status": status, "reason": reason, "key": r.key[:16],
               "wall_s": res.get("wall", float("nan"))}
        row.update(m)
        rows.append(row)
    return rows
