"""The study engine: scenarios x controllers x cases x seeds, on Dask, cached and resumable.

``uam-study SPEC.yaml --out DIR`` (no ROS: this module never imports rclpy).

A *study spec* (YAML, see ``config/study_smoke.yaml``) names the gain profile, the cases, the
controllers, the seeds, an optional duration and a list of *scenarios*. A scenario is a name
plus dotted configuration overrides (any key of ``config/uam.yaml``); it may *sweep*: each
axis of ``sweep`` is either a dotted key with a list of values or a mapping of labels to
override sets, and the scenario expands to every combination (a grid, e.g. disturbance level
x band for the ranking map). An optional ``tune`` section first tunes every controller with
the same budget (:mod:`uam_sim.study_tune`) and then runs the scenarios with the tuned gains
on the study's (held-out) seeds.

Every run is a :class:`uam_sim.batch.RunSpec` whose overrides are the run's *whole resolved
configuration* (every key, built once per scenario through :func:`load_config`), so a run
depends on its spec and the code only, wherever it executes. Its cache key is the SHA-256 of
that spec and of the code version (:func:`code_version`: a hash of the core's sources and of
the numeric libraries' versions). Finished runs are appended, one JSON line each, to
``DIR/cache.jsonl`` as soon as their task returns (one ``write`` per line, flushed and
fsynced per task): a SIGKILL loses at most the runs of the tasks in flight, and a re-run (or
a spec extended by seeds or scenarios) computes only what is not in the cache.

Execution: batches of runs are Dask tasks, sized to about TASK_TARGET_S of work each once
the first runs have timed one (two tasks in flight per worker), or ``batch`` runs if the spec
says so (``--scheduler tcp://HOST:PORT`` joins a running
cluster; the default starts a LocalCluster on 127.0.0.1 with one single-threaded worker
process per core, every port on the loopback; ``--scheduler serial`` runs in this process without Dask).
Progress with ETA goes to stderr. A run that diverges or is refused by its configuration is
recorded as failed with its reason and the study goes on; so is a run that saturates for more
than ``saturation_failure`` of its ticks (sustained saturation).

Outputs (:mod:`uam_sim.study_report`): ``DIR/runs.csv``, ``DIR/summary.json``,
``DIR/report.md`` and ``DIR/figures/*.png``.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import importlib.metadata
import itertools
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import yaml

from uam_control.config import (CASES, CONTROLLERS, PROFILES, ConfigError, flatten, load_config,
                                to_dict)
from uam_sim.batch import STATUS_FAILED, STATUS_OK, RunSpec, run_many, run_one

#: Format version of a cache line; part of every key.
CACHE_FORMAT = 1

#: Modules whose source decides a run's numbers (the code version hashes them).
_CODE_PACKAGES = ("uam_control", "uam_sim")
_CODE_EXCLUDE = {"study.py", "study_report.py", "study_tune.py", "report.py", "plots.py",
                 "mcap_io.py", "stop.py"}
_CODE_LIBS = ("numpy", "scipy", "numba", "llvmlite")


class StudyError(ValueError):
    """A study spec that cannot run (an ordinary user mistake): one line, exit status 2."""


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
            if rel.parts[0] in ("ros", "tools") or p.name in _CODE_EXCLUDE:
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


# ----------------------------------------------------------------------------- spec

_TOP_KEYS = {"name", "description", "profile", "cases", "controllers", "seeds", "duration",
             "batch", "overrides", "scenarios", "saturation_failure", "tune"}
_SCENARIO_KEYS = {"name", "description", "overrides", "sweep", "seeds", "cases"}
_SEED_KEYS = {"first", "count"}


@dataclass(frozen=True)
class Scenario:
    """One expanded scenario: ``name``, the group it came from, its sweep coordinates
    ``axes`` ((axis, label), ...) and its overrides (dotted key -> value)."""

    name: str
    group: str
    axes: tuple
    overrides: Mapping[str, Any]
    seeds: tuple | None = None     # None: the study's
    cases: tuple | None = None


@dataclass(frozen=True)
class Run:
    key: str
    scenario: Scenario
    spec: RunSpec


@dataclass
class Study:
    name: str
    description: str
    profile: str
    cases: tuple
    controllers: tuple
    seeds: tuple
    duration: float | None
    batch: int | None
    saturation_failure: float
    overrides: dict
    scenarios: list = field(default_factory=list)   # [Scenario]
    sweeps: dict = field(default_factory=dict)      # group -> [axis names]
    tune: dict | None = None
    source: str = ""


def _unknown(what: str, got: Iterable[str], known: set) -> None:
    bad = sorted(set(got) - known)
    if bad:
        raise StudyError(f"{what}: unknown key {bad[0]!r} (known: {', '.join(sorted(known))})")


def _mapping(what: str, v: Any) -> dict:
    if v is None:
        return {}
    if not isinstance(v, Mapping):
        raise StudyError(f"{what}: must be a mapping, got {v!r}")
    return {str(k): val for k, val in v.items()}


def parse_seeds(what: str, v: Any) -> tuple:
    """``[s, ...]`` or ``{first: F, count: N}`` -> a tuple of distinct seeds >= 0."""
    if isinstance(v, Mapping):
        _unknown(what, v, _SEED_KEYS)
        first, count = v.get("first", 0), v.get("count")
        for n, x, lo in (("first", first, 0), ("count", count, 1)):
            if isinstance(x, bool) or not isinstance(x, int) or x < lo:
                raise StudyError(f"{what}.{n} = {x!r}: must be an integer >= {lo}")
        return tuple(range(first, first + count))
    if isinstance(v, (list, tuple)) and v:
        for x in v:
            if isinstance(x, bool) or not isinstance(x, int) or x < 0:
                raise StudyError(f"{what}: seed {x!r} must be an integer >= 0")
        if len(set(v)) != len(v):
            raise StudyError(f"{what}: seeds repeat")
        return tuple(v)
    raise StudyError(f"{what} = {v!r}: must be a non-empty list of seeds or {{first: F, count: N}}")


def _choices(what: str, v: Any, allowed: Sequence[str], kind: str) -> tuple:
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, (list, tuple)) or not v:
        raise StudyError(f"{what} = {v!r}: must be a non-empty list of {kind}s")
    for x in v:
        if x not in allowed:
            raise StudyError(f"{what}: unknown {kind} {x!r} (known: {', '.join(allowed)})")
    if len(set(v)) != len(v):
        raise StudyError(f"{what}: a {kind} repeats")
    return tuple(v)


def _label(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_label(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _expand_sweep(what: str, sweep: Any) -> tuple[list[str], list[tuple[tuple, dict]]]:
    """The grid of a sweep: axis names and [(((axis, label), ...), overrides), ...]."""
    sweep = _mapping(what, sweep)
    if not sweep:
        raise StudyError(f"{what}: a sweep needs at least one axis")
    axes, levels = [], []
    for axis, vals in sweep.items():
        if isinstance(vals, Mapping):       # label -> overrides
            opts = []
            for lab, over in vals.items():
                opts.append((str(lab), _mapping(f"{what}.{axis}.{lab}", over)))
        elif isinstance(vals, (list, tuple)):   # dotted key -> values
            if "." not in axis:
                raise StudyError(f"{what}.{axis}: a list of values needs a dotted parameter "
                                 "name as the axis (or map labels to overrides)")
            opts = [(_label(x), {axis: x}) for x in vals]
        else:
            raise StudyError(f"{what}.{axis} = {vals!r}: must be a list of values or a mapping "
                             "of labels to overrides")
        if not opts:
            raise StudyError(f"{what}.{axis}: no values")
        axes.append(axis)
        levels.append(opts)
    grid = []
    for combo in itertools.product(*levels):
        coords = tuple((ax, lab) for ax, (lab, _) in zip(axes, combo))
        over: dict = {}
        for _, o in combo:
            over.update(o)
        grid.append((coords, over))
    return axes, grid


def _check_config(what: str, profile: str, overrides: Mapping[str, Any]):
    try:
        return _load(profile, overrides)
    except ConfigError as exc:
        raise StudyError(f"{what}: {exc}") from None


def _load(profile: str, overrides: Mapping[str, Any]):
    if profile in PROFILES:
        return load_config(profile=profile, overrides=dict(overrides))
    return load_config(profile, profile=None, overrides=dict(overrides))


def parse_study(data: Any, source: str = "spec", *, base_dir: Path | None = None) -> Study:
    """Validate a spec mapping into a :class:`Study`; a :class:`StudyError` names the first
    problem (an unknown key, a bad value or range, an unknown controller or case). Each
    scenario's configuration is built once here, so a bad override fails before any run."""
    if not isinstance(data, Mapping):
        raise StudyError(f"{source}: top level must be a mapping")
    _unknown(source, data, _TOP_KEYS)
    if "scenarios" not in data:
        raise StudyError(f"{source}: missing key 'scenarios'")
    name = str(data.get("name", Path(source).stem))
    profile = data.get("profile", "tuned")
    if not isinstance(profile, str):
        raise StudyError(f"profile = {profile!r}: must be {', '.join(PROFILES)} or a file")
    if profile not in PROFILES:
        p = Path(profile)
        if not p.is_absolute() and base_dir is not None and not p.is_file():
            p = base_dir / p
        if not p.is_file():
            raise StudyError(f"profile = {profile!r}: must be {', '.join(PROFILES)} or an "
                             "existing params file")
        profile = str(p.resolve())
    cases = _choices("cases", data.get("cases", list(CASES)), CASES, "case")
    controllers = _choices("controllers", data.get("controllers", list(CONTROLLERS)),
                           CONTROLLERS, "controller")
    seeds = parse_seeds("seeds", data.get("seeds", {"first": 0, "count": 1}))
    duration = data.get("duration")
    if duration is not None and (isinstance(duration, bool) or not isinstance(duration, (int, float))
                                 or not math.isfinite(duration) or duration <= 0):
        raise StudyError(f"duration = {duration!r}: must be a number > 0 (s) or null")
    batch = data.get("batch", "auto")
    if batch == "auto":
        batch = None
    elif isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise StudyError(f"batch = {batch!r}: must be an integer >= 1 or auto")
    satf = data.get("saturation_failure", 0.5)
    if isinstance(satf, bool) or not isinstance(satf, (int, float)) or not 0 < satf <= 1:
        raise StudyError(f"saturation_failure = {satf!r}: must be in (0, 1]")
    common = _mapping("overrides", data.get("overrides"))
    st = Study(name=name, description=str(data.get("description", "")), profile=profile,
               cases=cases, controllers=controllers, seeds=seeds,
               duration=None if duration is None else float(duration), batch=batch,
               saturation_failure=float(satf), overrides=common, source=source)
    scen = data["scenarios"]
    if not isinstance(scen, list) or not scen:
        raise StudyError("scenarios: must be a non-empty list")
    seen: set = set()
    for i, s in enumerate(scen):
        if not isinstance(s, Mapping) or "name" not in s:
            raise StudyError(f"scenarios[{i}]: must be a mapping with a 'name'")
        gname = str(s["name"])
        what = f"scenario {gname!r}"
        _unknown(what, s, _SCENARIO_KEYS)
        over = dict(common)
        over.update(_mapping(f"{what}.overrides", s.get("overrides")))
        sc_seeds = parse_seeds(f"{what}.seeds", s["seeds"]) if "seeds" in s else None
        sc_cases = _choices(f"{what}.cases", s["cases"], CASES, "case") if "cases" in s else None
        if "sweep" in s:
            axes, grid = _expand_sweep(f"{what}.sweep", s["sweep"])
            st.sweeps[gname] = axes
            expanded = [(f"{gname}[" + ", ".join(f"{a}={lab}" for a, lab in coords) + "]",
                         coords, {**over, **o}) for coords, o in grid]
        else:
            expanded = [(gname, (), over)]
        for sname, coords, o in expanded:
            if sname in seen:
                raise StudyError(f"{what}: the name {sname!r} repeats")
            seen.add(sname)
            _check_config(f"scenario {sname!r}", profile, o)
            st.scenarios.append(Scenario(sname, gname, coords, o, sc_seeds, sc_cases))
    if "tune" in data:
        from uam_sim.study_tune import parse_tune
        st.tune = parse_tune(data["tune"], st)
    return st


def load_study(path: str | os.PathLike) -> Study:
    p = Path(path)
    if not p.is_file():
        raise StudyError(f"{p}: no such study spec")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise StudyError(f"{p}: not valid YAML: {str(exc).splitlines()[0]}") from None
    return parse_study(data, str(p), base_dir=p.parent)


# ----------------------------------------------------------------------------- runs

def _resolved(profile: str, overrides: Mapping[str, Any]) -> dict:
    """The flattened, fully resolved configuration (without the seed)."""
    flat = flatten(to_dict(_load(profile, overrides)))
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
                                   overrides=items, duration=duration)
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


# ----------------------------------------------------------------------------- CLI

def run_study(st: Study, out: Path, *, scheduler: str | None = None, workers: int | None = None,
              quiet: bool = False, cache_path: Path | None = None, report: bool = True,
              doc: Path | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    cache = Cache(cache_path or out / "cache.jsonl")
    t0 = time.monotonic()
    info: dict = {"code_version": code_version()}
    try:
        with Executor(scheduler, workers) as ex:
            info["scheduler"] = ex.scheduler
            info["workers"] = ex.n_workers
            profile = st.profile
            extra: list[Run] = []
            base: list[Scenario] = []
            if st.tune is not None:
                from uam_sim.study_tune import tune
                tuned = tune(st, cache, ex, out, quiet=quiet)
                info["tune"] = tuned
                profile = tuned["profile_file"]
                # what changed: the plain scenarios again with the base profile's gains
                base = [dataclasses.replace(sc, name=f"{sc.name} (base gains)",
                                            group=f"{sc.group} (base gains)")
                        for sc in st.scenarios if sc.group not in st.sweeps]
                for sc in base:
                    extra += make_runs(st.profile, [sc], sc.cases or st.cases, st.controllers,
                                       sc.seeds or st.seeds, st.duration)
                st.scenarios = st.scenarios + base
            runs = [r for sc in st.scenarios if sc not in base
                    for r in make_runs(profile, [sc], sc.cases or st.cases, st.controllers,
                                       sc.seeds or st.seeds, st.duration)] + extra
            info["execution"] = execute(runs, cache, ex, batch=st.batch, label=st.name,
                                        quiet=quiet)
    finally:
        cache.close()
    info["wall_s"] = time.monotonic() - t0
    rows = rows_of(runs, cache, st.saturation_failure)
    from uam_sim import study_report
    study_report.write_csv(rows, out / "runs.csv")
    if report:
        study_report.write_outputs(st, rows, out, info, doc=doc)
    return {"rows": rows, "info": info}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uam-study", description=__doc__.split("\n\n")[0])
    p.add_argument("spec", help="study spec (YAML), e.g. config/study_smoke.yaml")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (and its cache)")
    p.add_argument("--scheduler", metavar="ADDR", default=None,
                   help="tcp://HOST:PORT of a running Dask scheduler; 'serial' runs in this "
                        "process without Dask (default: a LocalCluster on 127.0.0.1)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--cache", type=Path, default=None, metavar="FILE",
                   help="cache file (default: DIR/cache.jsonl)")
    p.add_argument("--doc", type=Path, default=None, metavar="FILE",
                   help="also write the report to FILE, its figures beside it")
    p.add_argument("--no-report", action="store_true", help="runs.csv only")
    p.add_argument("--check", action="store_true", help="validate the spec, count the runs, exit")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return p


def _terminate(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv=None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    import signal
    # SIGTERM like Ctrl-C: the LocalCluster's workers are ended before this process goes
    signal.signal(signal.SIGTERM, _terminate)
    if args.workers is not None and args.workers < 1:
        print("uam-study: --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        st = load_study(args.spec)
        if args.check:
            n = len(study_runs(st))
            print(f"{args.spec}: OK, {len(st.scenarios)} scenario(s), {n} runs"
                  + (", plus tuning" if st.tune else ""))
            return 0
        res = run_study(st, Path(args.out), scheduler=args.scheduler, workers=args.workers,
                        quiet=args.quiet, cache_path=args.cache, report=not args.no_report,
                        doc=args.doc)
    except StudyError as exc:
        print(f"uam-study: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("uam-study: interrupted (finished runs are in the cache; run again to resume)",
              file=sys.stderr)
        return 130
    ex = res["info"]["execution"]
    nf = sum(1 for r in res["rows"] if r["status"] != STATUS_OK)
    print(f"uam-study: {len(res['rows'])} runs ({ex['computed']} computed, {ex['cached']} from "
          f"the cache, {nf} failed) in {res['info']['wall_s']:.1f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
