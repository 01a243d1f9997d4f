"""The study engine, ``uam-study``: scenarios x controllers x cases x seeds, on Dask, cached
and resumable (no ROS). The format and the design: :mod:`uam_sim.study.cli`.

Modules, each importing only from those before it:

* :mod:`~uam_sim.study.spec`: parsing and validating a study spec (:class:`StudyError`,
  :func:`parse_study`, :func:`load_study`, the ``tune`` section);
* :mod:`~uam_sim.study.engine`: the runs, their cache, their execution (Dask or serial), the rows;
* :mod:`~uam_sim.study.tune`: the fair tuning (same budget, sampler and objective for all);
* :mod:`~uam_sim.study.report`: runs.csv, the kept data (runs.csv.gz, summary.json),
  report.md and the figures, and the statistics;
* :mod:`~uam_sim.study.cli`: :func:`run_study` and the ``uam-study`` command (:func:`main`);
* :mod:`~uam_sim.study.headline`: docs/results.md's headline from the published summaries.

This package re-exports their public names (the tuning entry point is ``study.tune.tune``:
``study.tune`` is the module).
"""
from uam_sim.study.spec import (SPACES, Scenario, Study, StudyError, load_profile, load_study,
                                parse_seeds, parse_study, parse_tune)
from uam_sim.study.engine import (CACHE_FORMAT, MAX_BATCH, METRIC_ORDER, TASK_TARGET_S, Cache,
                                  Executor, Progress, Run, code_version, execute, make_runs,
                                  next_batch, rows_of, run_batch, run_key, study_runs)
from uam_sim.study.tune import candidates, tune_markdown, write_profile
from uam_sim.study.report import (BOOT_RESAMPLES, PERM_RESAMPLES, box_plot, comparisons,
                                  controller_stats, forest_plot, holm, paired_reduction,
                                  ranking_map, read_csv, read_kept, render, sensor_resolution,
                                  sign_flip_pvalue, wilson, winners, write_csv, write_kept,
                                  write_outputs)
from uam_sim.study.cli import build_parser, main, report_from_data, run_study

__all__ = [
    "SPACES", "Scenario", "Study", "StudyError", "load_profile", "load_study", "parse_seeds",
    "parse_study", "parse_tune",
    "CACHE_FORMAT", "MAX_BATCH", "METRIC_ORDER", "TASK_TARGET_S", "Cache", "Executor", "Progress",
    "Run", "code_version", "execute", "make_runs", "next_batch", "rows_of", "run_batch", "run_key",
    "study_runs",
    "candidates", "tune_markdown", "write_profile",
    "BOOT_RESAMPLES", "PERM_RESAMPLES", "box_plot", "comparisons", "controller_stats",
    "forest_plot", "holm", "paired_reduction", "ranking_map", "read_csv", "read_kept", "render",
    "sensor_resolution", "sign_flip_pvalue", "wilson", "winners", "write_csv", "write_kept",
    "write_outputs",
    "build_parser", "main", "report_from_data", "run_study",
]
