"""Reading what a run's processes left, and its recording against it.

Every process of a run writes an end record (``logs/<name>.end.json``,
:func:`uam_control.ros.interface.write_end_record`): how each of its nodes ended, why, what
it published per topic, the publishers it saw that are not the run's own. This module reads
those (not the log text, but for the last error line of a process that wrote no record):
:func:`failed_node` and :func:`blame` name the node that failed and why,
:func:`published_counts` and :func:`integrity_report` sum them over a run, and
:func:`read_session` checks the recording against them once the run has ended. Nothing here
starts or signals a process.
"""
from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

from uam_control.ros.interface import (EXIT_ABORTED, EXIT_CONFLICT, EXIT_ERROR, EXIT_OK,
                                       EXIT_TIMEOUT, STACK_TOPIC_NAMES, read_end_record)
from uam_control.tools.run import RunError
from uam_control.tools.run.options import RunPlan

EXIT_MEANING = {EXIT_ERROR: f'failed (exit {EXIT_ERROR}: an error)',
                EXIT_TIMEOUT: f'timed out (exit {EXIT_TIMEOUT}: a peer is missing)',
                EXIT_ABORTED: f'aborted (exit {EXIT_ABORTED}: another node failed)',
                EXIT_CONFLICT: f'ended the run on a conflict (exit {EXIT_CONFLICT}: a publisher '
                               "that is not the run's own)"}


def describe_exit(rc: int) -> str:
    """A process's exit code in words: ``was killed by SIGKILL``, ``timed out (exit 3: ...``."""
    if rc < 0:
        try:
            return f'was killed by {signal.Signals(-rc).name}'
        except ValueError:
            return f'was killed by signal {-rc}'
    return EXIT_MEANING.get(rc, f'exited with code {rc}')


def last_error(path: Path) -> str:
    """The most telling line of a node's stderr: its last error line, else its last line."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors='replace').splitlines() if ln.strip()]
    except OSError:
        return ''
    for ln in reversed(lines):
        if '[ERROR]' in ln or 'Error' in ln or 'failed' in ln:
            return ln
    return lines[-1] if lines else ''


def end_record_path(log_dir: Path, name: str) -> Path:
    """Where the process ``name`` of a run writes its end record."""
    return log_dir / f'{name}.end.json'


def published_counts(paths: Sequence[Path]) -> dict[str, int]:
    """Topic -> messages published, summed over the nodes of the end records at ``paths``
    (:func:`uam_control.ros.interface.write_end_record`; a missing record counts nothing)."""
    total: dict[str, int] = {}
    for path in paths:
        rec = read_end_record(path)
        for node in (rec or {}).get('nodes', ()):
            for topic, n in (node.get('published') or {}).items():
                total[topic] = total.get(topic, 0) + int(n)
    return dict(sorted(total.items()))


def integrity_report(paths: Sequence[Path]) -> dict[str, dict]:
    """What the nodes of a run saw of publishers that are not the run's own, from their
    end records: ``conflicts`` (topic -> the first conflict seen, real time: the run went
    on; topic -> node -> what it saw), ``foreign_publishers`` (topic -> the node and GID of
    each, ``(matched)`` when it was) and
    ``parameters_refused`` (node -> {parameter: refusals})."""
    conflicts: dict[str, dict[str, str]] = {}
    foreign: dict[str, list[str]] = {}
    refused: dict[str, dict[str, int]] = {}
    for path in paths:
        for node in (read_end_record(path) or {}).get('nodes', ()):
            for topic, text in (node.get('conflicts') or {}).items():
                conflicts.setdefault(topic, {})[node.get('node')] = text
            for topic, who in (node.get('foreign_publishers') or {}).items():
                have = foreign.setdefault(topic, [])
                have.extend(w for w in who if w not in have)
            if node.get('parameters_refused'):
                refused[node.get('node')] = dict(node['parameters_refused'])
    return {'conflicts': conflicts, 'foreign_publishers': dict(sorted(foreign.items())),
            'parameters_refused': refused}


def scheduling_report(log_dir: Path, names: Sequence[str]) -> dict[str, dict | None]:
    """Process -> the real-time scheduling in force in it, from its end record
    (``scheduling``, :func:`uam_control.realtime.in_force`: policy, priority, every
    thread's, CPUs, memory locked, what was asked and the warning); None without one."""
    return {n: (read_end_record(end_record_path(log_dir, n)) or {}).get('scheduling')
            for n in names}


def scheduling_lines(report: Mapping[str, dict | None]) -> list[str]:
    """What ``uam-case`` prints of :func:`scheduling_report`: one line of every process's
    scheduling, then each process's warning (a refusal) as it gave it; nothing when no
    process was asked for real-time scheduling and none warned."""
    from uam_control.realtime import summary
    asked = any((r or {}).get('requested', {}).get('policy') or (r or {}).get('requested', {})
                .get('cpus') for r in report.values())
    if not asked:
        return []
    lines = ['scheduling: ' + '; '.join(f'{n} {summary(r)}' for n, r in report.items())]
    lines += [f'{n}: {r["warning"]}' for n, r in report.items() if r and r.get('warning')]
    return lines


def interrupted_node(record: Mapping[str, Any] | None) -> tuple[str | None, str]:
    """(node, reason) of a node that a signal interrupted while its run was on, and which
    so ended the run for every node (``ended_run`` in a process's end record: the process
    exits 0, as on any signal); (None, '') when there is none."""
    for n in (record or {}).get('nodes', ()):
        if n.get('ended_run'):
            return n.get('node'), n.get('reason') or 'interrupted'
    return None, ''


def failed_node(record: Mapping[str, Any] | None) -> tuple[str | None, str]:
    """(node, reason) of the node that failed first in a process's end record: one that
    ended with an exit code other than 0 and 4 (4 only relays another's failure), else
    one with 4; (None, '') when none failed or there is no record."""
    nodes = [n for n in (record or {}).get('nodes', ()) if n.get('exit_code') not in (None, EXIT_OK)]
    nodes.sort(key=lambda n: n.get('exit_code') == EXIT_ABORTED)
    if nodes:
        return nodes[0].get('node'), nodes[0].get('reason') or ''
    if record and record.get('exit_code') not in (None, EXIT_OK) and record.get('reason'):
        return None, record['reason']
    return None, ''


def blame(process: str, rc: int, log_dir: Path) -> tuple[str, str]:
    """(node, what happened) for ``process`` of a run, which ended with ``rc`` != 0 and is
    the culprit: ``node`` is the process, or for the composed process the node in it that
    failed first (its end record says which); the text is ``node 'plant' timed out (exit 3:
    ...): <reason>``, the reason from the end record, else the last error line of its
    stderr (a process killed by a signal has neither)."""
    inner, detail = None, ''
    if process != 'recorder' and rc > 0:
        # what the process itself says happened (its end record), not its log text
        inner, detail = failed_node(read_end_record(end_record_path(log_dir, process)))
        if not detail:     # no record (it could not write one): its last error line
            detail = last_error(log_dir / f'{process}.err')
    elif rc > 0:
        detail = last_error(log_dir / f'{process}.err')
    if process != 'composed':
        inner = None
    who = f"node '{inner}' (composed process)" if inner else (
        'the recorder' if process == 'recorder' else f"node '{process}'")
    return inner or process, f'{who} {describe_exit(rc)}' + (f': {detail}' if detail else '')


class SessionReading(NamedTuple):
    """A completed run's recording, checked against its processes' end records."""

    analysis: Any        #: the recording analysed (uam_control.tools.analyze.SessionAnalysis)
    published: dict      #: topic -> messages the run's nodes published
    integrity: dict      #: :func:`integrity_report`, with ``alien_messages`` (topic -> count)


def read_session(plan: RunPlan) -> SessionReading:
    """Analyse the recording of a run whose processes all ended well, and check it against
    what they published: every message recorded, none that the run did not publish (but
    on a conflict the run went on with, in real time, which is printed, as are the foreign
    publishers the nodes saw and a run without metrics).

    Raises
    ------
    RunError
        The recording cannot be analysed or is incomplete, a node wrote no end record, the
        recorder lost messages, or the recording holds messages from outside the run.
    """
    # (imported here: the analysis loads numpy, which a run refused on its arguments should
    # not wait for)
    from uam_control.tools.analyze import AnalysisError, load_session

    opts = plan.options
    label, recording, log_dir = opts.label, opts.recording, opts.log_dir
    names = plan.processes
    try:
        analysis = load_session(recording)
    except AnalysisError as exc:
        raise RunError(f'{label}: the recording cannot be analysed: {exc}', 'recorder') from None
    if analysis.cut_short:
        raise RunError(f'{label}: the run completed but its recording is incomplete: '
                       f'{"; ".join(analysis.cut_reasons)}\n  recording: {recording}', 'recorder')
    published = published_counts([end_record_path(log_dir, n) for n in names])
    missing = [n for n in names if read_end_record(end_record_path(log_dir, n)) is None]
    if missing:
        raise RunError(f'{label}: no end record from {", ".join(missing)} (cannot check the '
                       f'recording against what was published)\n  logs: {log_dir}', missing[0])
    lost = {t: (n, analysis.counts.get(t, 0)) for t, n in published.items()
            if analysis.counts.get(t, 0) < n}
    if lost:
        raise RunError(f'{label}: the recorder lost messages (topic: published, recorded): '
                       + ', '.join(f'{t}: {n}, {r}' for t, (n, r) in lost.items())
                       + f'\n  recording: {recording}', 'recorder')
    integrity = integrity_report([end_record_path(log_dir, n) for n in names])
    alien = {t: (published.get(t, 0), r) for t, r in analysis.counts.items()
             if t in STACK_TOPIC_NAMES and r > published.get(t, 0)}
    if alien:
        text = ('the recording holds messages that no node of the run published (topic: '
                'published, recorded): ' + ', '.join(f'{t}: {n}, {r}' for t, (n, r) in alien.items()))
        if not integrity['conflicts']:   # (a conflict the run went on with says why)
            raise RunError(f'{label}: {text}; a publisher outside the run reached it\n'
                           f'  recording: {recording}', 'recorder')
        print(f'uam-case: {label}: {text} (the conflict below)', file=sys.stderr)
    integrity['alien_messages'] = {t: r - n for t, (n, r) in alien.items()}
    for topic, seen in integrity['conflicts'].items():
        for node, text in seen.items():
            print(f'uam-case: {label}: CONFLICT (the run went on, real time): {node}: {text}',
                  file=sys.stderr)
    for topic, who in integrity['foreign_publishers'].items():
        print(f"uam-case: {label}: {topic}: publishers that are not the run's own: "
              f'{"; ".join(who)}', file=sys.stderr)
    if analysis.metrics_error:
        print(f'uam-case: {label}: no metrics: {analysis.metrics_error}', file=sys.stderr)
    return SessionReading(analysis, published, integrity)
