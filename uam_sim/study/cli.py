"""The study engine: scenarios x controllers x cases x seeds, on Dask, cached and resumable.

``uam-study SPEC.yaml --out DIR`` (no ROS: this module never imports rclpy).

A *study spec* (YAML, see ``config/study_smoke.yaml``) names the gain profile, the cases, the
controllers, the seeds, an optional duration and a list of *scenarios*. A scenario is a name
plus dotted configuration overrides (any key of ``config/uam.yaml``); it may *sweep*: each
axis of ``sweep`` is either a dotted key with a list of values or a mapping of labels to
override sets, and the scenario expands to every combination (a grid, e.g. disturbance level
x band for the ranking map). An optional ``tune`` section first tunes every controller with
the same budget (:mod:`uam_sim.study.tune`) and then runs the scenarios with the tuned gains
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

Outputs (:mod:`uam_sim.study.report`): ``DIR/runs.csv``, the kept data ``DIR/runs.csv.gz``
and ``DIR/summary.json``, ``DIR/report.md`` and ``DIR/figures/*.png``; with ``--doc
docs/study.md`` also that page, its figures and its kept data in ``docs/study/``.
``uam-study SPEC --from-data docs/study`` recomputes a report from kept data alone, running
nothing (about 20 s of CPU here): to stdout, or to ``--doc``/``--out`` files.

Modules (imports go one way, each only from those before it): :mod:`~uam_sim.study.spec`
(the spec), :mod:`~uam_sim.study.engine` (runs, cache, execution, rows),
:mod:`~uam_sim.study.tune` (the fair tuning), :mod:`~uam_sim.study.report` (the outputs) and
this one, :mod:`~uam_sim.study.cli` (:func:`run_study`, the ``uam-study`` command).
"""
from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import time
from pathlib import Path

from uam_sim.batch import STATUS_OK
from uam_sim.study.engine import (Cache, Executor, Run, code_version, execute, make_runs, rows_of,
                                  study_runs)
from uam_sim.study.report import read_kept, render, write_csv, write_outputs
from uam_sim.study.spec import Scenario, Study, StudyError, load_study
from uam_sim.study.tune import tune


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
                tuned = tune(st, cache, ex, out, quiet=quiet)
                info["tune"] = tuned
                profile = tuned["profile_file"]
                base = add_base_scenarios(st)
                for sc in base:
                    extra += make_runs(st.profile, [sc], sc.cases or st.cases, st.controllers,
                                       sc.seeds or st.seeds, st.duration)
            runs = [r for sc in st.scenarios if sc not in base
                    for r in make_runs(profile, [sc], sc.cases or st.cases, st.controllers,
                                       sc.seeds or st.seeds, st.duration)] + extra
            info["execution"] = execute(runs, cache, ex, batch=st.batch, label=st.name,
                                        quiet=quiet)
    finally:
        cache.close()
    info["wall_s"] = time.monotonic() - t0
    rows = rows_of(runs, cache, st.saturation_failure)
    write_csv(rows, out / "runs.csv")
    if report:
        write_outputs(st, rows, out, info, doc=doc)
    return {"rows": rows, "info": info}


def add_base_scenarios(st: Study) -> list[Scenario]:
    """A tuned study's plain scenarios again with the base profile's gains ("(base gains)"),
    appended to ``st.scenarios``: what the tuning changed."""
    base = [dataclasses.replace(sc, name=f"{sc.name} (base gains)",
                                group=f"{sc.group} (base gains)")
            for sc in st.scenarios if sc.group not in st.sweeps]
    st.scenarios = st.scenarios + base
    return base


def report_from_data(st: Study, data: Path, *, out: Path | None = None,
                     doc: Path | None = None) -> str:
    """The report of ``st`` recomputed from its kept data (``data``: a folder with
    runs.csv.gz and summary.json, as ``--doc`` writes them), running nothing. Writes
    ``out``/``doc`` as a study run would; returns the markdown of ``doc`` (or of
    ``data``.md)."""
    try:
        rows, kept = read_kept(data)
    except FileNotFoundError as exc:
        raise StudyError(f"--from-data {data}: {exc.strerror}: {exc.filename}") from None
    if kept.get("study") != st.name:
        raise StudyError(f"--from-data {data}: the data of study {kept.get('study')!r}, "
                         f"not of {st.name!r}")
    info = kept["info"]
    if st.tune is not None and "tune" in info:
        add_base_scenarios(st)
    if out is not None or doc is not None:
        write_outputs(st, rows, out, info, doc=doc)
    md, _ = render(st, rows, info, doc or Path(f"{data}.md"))
    return md


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uam-study", description=__doc__.split("\n\n")[0])
    p.add_argument("spec", help="study spec (YAML), e.g. config/study_smoke.yaml")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (and its cache); required unless --from-data")
    p.add_argument("--from-data", type=Path, default=None, metavar="DIR",
                   help="recompute the report from kept data (DIR/runs.csv.gz, DIR/summary.json, "
                        "e.g. docs/study), running nothing: to stdout, or to --doc/--out")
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
    # SIGTERM like Ctrl-C: the LocalCluster's workers are ended before this process goes
    signal.signal(signal.SIGTERM, _terminate)
    if args.workers is not None and args.workers < 1:
        print("uam-study: --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        st = load_study(args.spec)
        if args.from_data is not None:
            md = report_from_data(st, args.from_data, out=args.out, doc=args.doc)
            if args.out is None and args.doc is None:
                sys.stdout.write(md)
            return 0
        if args.check:
            n = len(study_runs(st))
            print(f"{args.spec}: OK, {len(st.scenarios)} scenario(s), {n} runs"
                  + (", plus tuning" if st.tune else ""))
            return 0
        if args.out is None:
            raise StudyError("--out DIR is required (unless --from-data)")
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
