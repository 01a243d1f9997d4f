#!/usr/bin/env python3
"""Build docs/benchmarks.md from the JSON the bench scripts wrote (results/bench/*.json)
and the profiles in docs/profiles/.

    .venv/bin/python bench/report.py [--results results/bench] [--out docs/benchmarks.md]

Run it after the benches (``make bench`` does both); a missing JSON file leaves its section
saying so, so that the document can be regenerated from any subset.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ("case2", "fontsm_dob")


def _load(d: Path, name: str):
    p = d / f"{name}.json"
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def _f(v, fmt="{:.2f}", none="-"):
    if v is None:
        return none
    try:
        return fmt.format(v)
    except (ValueError, TypeError):
        return str(v)


def _met(ok) -> str:
    return "-" if ok is None else ("**met**" if ok else "not met")


def _profile_part(path: Path, header: str = "## by part") -> str:
    """The 'by part' block and the first own-time rows of a profile file, as a code block."""
    try:
        text = path.read_text()
    except OSError:
        return f"(no profile: {path.relative_to(ROOT)} is missing; run bench/profile_hot.py)\n"
    m = re.search(re.escape(header) + r"\n\n(.*?)\n\n", text, re.S)
    own = re.search(r"## functions by own time\n\n(.*?)(\n\n|$)", text, re.S)
    first = [ln for ln in text.splitlines() if ln.startswith(("plant:", "samples:"))]
    out = "\n".join(first) + "\n\nby part:\n" + (m.group(1) if m else "(none)")
    if own:
        out += "\n\ntop functions by own time:\n" + "\n".join(own.group(1).splitlines()[:12])
    return "```\n" + out + "\n```\n"


def _separate_part(path: Path) -> str:
    """The per-node table of separate_lockstep_pyspy.txt: busy share and the split by part."""
    try:
        text = path.read_text()
    except OSError:
        return f"(no profile: {path.relative_to(ROOT)} is missing; run bench/profile_hot.py)\n"
    cols = (("rclpy EventsExecutor, native", "rclpy executor, native (take, deserialise, dispatch)"),
            ("rclpy executor / messaging", "rclpy in Python (publish, ...)"),
            ("node glue", "node glue, messages"),
            ("numpy core", "numpy core"))
    rows = ["| node | busy (share of a core) | " + " | ".join(c[1] for c in cols) + " |",
            "|---|---:|" + "---:|" * len(cols)]
    for sec in re.split(r"\n(?=# \w+: busy)", text)[1:]:
        head = re.match(r"# (\w+): busy (\d+) %", sec)
        part = re.search(r"## by part\n\n(.*?)\n\n", sec, re.S)
        if not head or not part:
            continue
        shares = {c[0]: 0.0 for c in cols}
        for ln in part.group(1).splitlines():
            v, _, name = ln.strip().partition("%  ")
            for key, _ in cols:
                if name.startswith(key):
                    shares[key] += float(v)
        rows.append(f"| {head.group(1)} | {head.group(2)} % | "
                    + " | ".join(f"{shares[k]:.0f} %" for k, _ in cols) + " |")
    speed = next((ln for ln in text.splitlines() if ln.startswith("plant:")), "")
    return "\n".join(rows) + ("\n\n" + speed.replace("plant: ", "Plant: ") if speed else "") + "\n"


def machine_section(sources: dict) -> str:
    m = next((s["machine"] for s in sources.values() if s and "machine" in s), None)
    if m is None:
        return "No benchmark results found (run `make bench`).\n"
    lines = ["| | |", "|---|---|",
             f"| CPU | {m['cpu']} |", f"| cores | {m['cores']} (usable {m.get('cores_usable')}) |",
             f"| RAM | {m['ram_gib']} GiB |", f"| OS | {m['os']} |",
             f"| Python | {m['python']} |",
             f"| numpy, scipy, rclpy | {m['numpy']}, {m['scipy']}, {m['rclpy']} (ROS 2 Jazzy wheels, "
             "rmw Fast DDS, EventsExecutor) |"]
    lines.append("")
    lines.append("| bench | run at (UTC) | commit | load average at start (1, 5, 15 min) |")
    lines.append("|---|---|---|---|")
    for name, s in sources.items():
        if s and "machine" in s:
            mm = s["machine"]
            la = ", ".join(f"{v:.2f}" for v in mm["loadavg_at_start"]) if mm.get("loadavg_at_start") else "-"
            lines.append(f"| {name} | {mm['date_utc']} | {mm.get('git_commit')} | {la} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", type=Path, default=ROOT / "results" / "bench")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks.md")
    args = ap.parse_args(argv)
    sim = _load(args.results, "simulate")
    frac = _load(args.results, "fractional")
    stack = _load(args.results, "stack")
    core = _load(args.results, "core_stack")
    sources = {"bench_simulate.py": sim, "bench_fractional.py": frac, "bench_stack.py": stack,
               "bench_core_stack.py": core}

    def core_cells(mode, key, fmt):
        """(baseline, current) ranges over the repeats of bench_core_stack.py."""
        out = []
        for who in ("baseline", "current"):
            runs = core["results"][who][mode]
            vals = [r["cpu_ms_per_tick"].get("composed") if key == "cpu" else r.get(key) for r in runs]
            vals = [v for v in vals if v is not None]
            out.append("-" if not vals else fmt.format(min(vals)) + "-" + fmt.format(max(vals)))
        return out
    rows = {r["variant"]: r for r in (stack or {}).get("rows", [])}

    def srow(v):
        return rows.get(v, {})

    # ----------------------------------------------------------------- the closing table
    summary = []   # (figure, target, measured, met)
    if sim and "simulate" in sim:
        d = next((r for r in sim["simulate"] if r["run"] == "/".join(DEFAULT)), None)
        lo = min(r["current"] for r in sim["simulate"])
        hi = max(r["current"] for r in sim["simulate"])
        if d:
            summary.append((f"in-process `simulate()`, x real time (case2 fontsm_dob; all six: {lo:.1f}-{hi:.1f}; "
                            f"{sim['baseline']}: {d['baseline']:.2f})", ">= 40", f"{d['current']:.1f}",
                            d["current"] >= 40))
        mr = sim["many_runs"]["current"]["2"]["runs_per_minute"]
        mb = sim["many_runs"]["baseline"]["2"]["runs_per_minute"]
        summary.append((f"many runs (`uam_sim.batch.run_many`), 5 s case-2 runs per minute on 2 cores "
                        f"({sim['baseline']}: {mb:.0f})", ">= 2000", f"{mr:.0f}", mr >= 2000))
        st = sim["startup_s"]
        worst = max(st["current"][n] - st["baseline"][n] for n in st["current"])
        best = min(st["current"][n] - st["baseline"][n] for n in st["current"])
        summary.append((f"a node's core starts (import, objects, first tick) at most 0.3 s slower than at "
                        f"{sim['baseline']}", "<= +0.3 s", f"{best:+.2f} to {worst:+.2f} s", worst <= 0.3))
    if core:
        b, c = core_cells("lockstep", "speed", "{:.2f}")
        lo = min(r["speed"] for r in core["results"]["current"]["lockstep"])
        summary.append((f"composed lockstep, no recorder, x real time ({core['baseline']}: {b})", ">= 5", c, lo >= 5))
        b, c = core_cells("realtime", "cpu", "{:.3f}")
        hi = max(r["cpu_ms_per_tick"].get("composed", 9) for r in core["results"]["current"]["realtime"])
        summary.append((f"composed realtime 1 kHz, no recorder, CPU of the process per tick ({core['baseline']}: "
                        f"{b} ms)", "<= 0.3 ms", c + " ms", hi <= 0.3))
    if stack:
        t = stack["targets"]
        for v, label in (("lockstep_separate_rec", "lockstep, separate processes, recorded (`uam-case`)"),
                         ("lockstep_separate_norec", "lockstep, separate processes, no recorder")):
            r = srow(v)
            summary.append((label + ", x real time", f">= {t['lockstep_separate']:g}", _f(r.get("speed")),
                            None if r.get("speed") is None else r["speed"] >= t["lockstep_separate"]))
        for v, label in (("lockstep_composed_rec", "lockstep, composed, recorded (`uam-case --processes composed`)"),
                         ("lockstep_composed_norec", "lockstep, composed, no recorder")):
            r = srow(v)
            summary.append((label + ", x real time", f">= {t['lockstep_composed']:g}", _f(r.get("speed")),
                            None if r.get("speed") is None else r["speed"] >= t["lockstep_composed"]))
        for v, label in (("realtime_composed_rec", "realtime 1 kHz, composed, recorded"),
                         ("realtime_composed_norec", "realtime 1 kHz, composed, no recorder")):
            r = srow(v)
            # On time = the command back within the 1 ms period of its tick (state published ->
            # command at the plant, `within_1ms`) with the periods kept (x real time ~1: after an
            # overrun the plant restarts its schedule, and a tick stepped with its own command in
            # a stretched period is not on time). The plant's `on_time` alone (the command of the
            # tick was there when it stepped) says 100 % even when every period overran.
            w1, spd, share = r.get("within_1ms"), r.get("speed"), r.get("on_time_share")
            ok = None if w1 is None or spd is None else (w1 >= t["realtime_composed_on_time"] and spd >= 0.99)
            summary.append((label + ": commands within the 1 ms period, at 1 kHz",
                            f">= {100 * t['realtime_composed_on_time']:g} %",
                            f"{_f(w1, '{:.1%}')} within 1 ms at {_f(spd)}x real time "
                            f"({_f(r.get('overruns'), '{:d}')} overruns; stepped with their own command "
                            f"{_f(share, '{:.1%}')})", ok))
    if frac:
        s1 = [r for r in frac["rows"] if r["operator"] == "streaming" and r["channels"] == 1]
        summary.append(("streaming fractional operator, us per step (worst of 5 k, 360 k, 3.6 M samples); "
                        "memory constant", f"<= {frac['target_us']:g} us, constant",
                        f"{frac['streaming_worst_us']:.2f} us, "
                        + ("constant" if frac["streaming_memory_constant"] else "NOT constant")
                        + f" ({s1[0]['memory_nbytes'] / 1024:.1f} KiB)" if s1 else "",
                        frac["streaming_worst_us"] <= frac["target_us"] and frac["streaming_memory_constant"]))

    out = []
    w = out.append
    w("# Benchmarks\n")
    w("Generated by `bench/report.py` from `results/bench/*.json` (written by the bench scripts) "
      "and `docs/profiles/`; regenerate with `make bench`, or run the scripts one by one:\n")
    w("```sh\n.venv/bin/python bench/bench_simulate.py     # 1. in-process simulate(), per controller and case, per-tick breakdown\n"
      ".venv/bin/python bench/bench_stack.py        # 2, 3, 5, 6. lockstep and realtime over topics, recorder, start-up\n"
      ".venv/bin/python bench/bench_fractional.py   # 4. fractional operators at 5 k, 360 k, 3.6 M samples\n"
      ".venv/bin/python bench/profile_hot.py        # profiles -> docs/profiles/\n"
      ".venv/bin/python bench/report.py             # this file\n```\n")
    w("They are benchmarks, not timed tests: they print their figures and write them as JSON, and "
      "nothing fails on a slow figure. Where two things are compared (the operators; the stack "
      "variants) they are measured in one run, one after the other, because these machines are noisy.\n")
    w("## Machine\n")
    w(machine_section(sources))

    w("\n## Figures against the targets\n")
    w("Default case: case2 with FONTSM-DOB (what `uam-case --case case2 --controller fontsm_dob` runs), 5 s.\n")
    w("| figure | target | measured | |")
    w("|---|---|---|---|")
    for fig, tgt, val, ok in summary:
        w(f"| {fig} | {tgt} | {val} | {_met(ok)} |")
    w("")

    # ----------------------------------------------------------------- 1. simulate
    w("## 1. The numeric core, beside the code before the compiled core\n")
    if sim and "simulate" in sim:
        b = sim["baseline"]
        w(f"`bench/bench_simulate.py`: both codes from this venv in one run, interleaved, best of "
          f"{sim['repeat']} ({b} extracted with `git archive`).\n")
        w(f"| run | {b} x real time | now x real time | speed-up |")
        w("|---|---:|---:|---:|")
        for r in sim["simulate"]:
            w(f"| {r['run']} | {r['baseline']:.2f} | {r['current']:.1f} | {r['current'] / r['baseline']:.1f}x |")
        w("\nThe per-tick calls a node makes (us per tick, case 2 FONTSM-DOB, one Python call each):\n")
        w(f"| call | {b} | now |")
        w("|---|---:|---:|")
        for p, v in sim["objects_us"]["baseline"].items():
            w(f"| {p.replace('_', ' ')} | {v:.1f} | {sim['objects_us']['current'][p]:.1f} |")
        w("\nMany runs, 5 s case-2 runs per minute (metrics included):\n")
        w(f"| workers | {b} | now |")
        w("|---:|---:|---:|")
        for k in ("1", "2"):
            w(f"| {k} | {sim['many_runs']['baseline'][k]['runs_per_minute']:.0f} | "
              f"{sim['many_runs']['current'][k]['runs_per_minute']:.0f} |")
        w("\nStart-up of each node's core in a fresh process (import with rclpy, core objects, first "
          "tick), s, cache warm:\n")
        w(f"| node | {b} | now | difference |")
        w("|---|---:|---:|---:|")
        for n, v in sim["startup_s"]["baseline"].items():
            c = sim["startup_s"]["current"][n]
            w(f"| {n} | {v:.3f} | {c:.3f} | {c - v:+.3f} |")
        cc = sim["compile"]
        w(f"\nCompile cost: every kernel into an empty cache {cc['compile_all_s']:.1f} s; loaded from the "
          f"cache by a new process {cc['load_all_s']:.2f} s.\n")
        if core:
            w(f"The composed process without recorder (`bench/bench_core_stack.py`, {core['baseline']} and now "
              f"alternating in one run, {len(core['results']['current']['lockstep'])} repeats):\n")
            w(f"| figure | {core['baseline']} | now |")
            w("|---|---:|---:|")
            for label, mode, key, fmt in (("composed lockstep, no recorder, x real time", "lockstep", "speed", "{:.2f}"),
                                          ("composed realtime, no recorder, CPU of the process per tick (ms)",
                                           "realtime", "cpu", "{:.3f}"),
                                          ("composed realtime, no recorder, commands within 1 ms", "realtime",
                                           "within_1ms", "{:.1%}")):
                b, c = core_cells(mode, key, fmt)
                w(f"| {label} | {b} | {c} |")
            w("")
    elif sim:
        w(f"Simulated seconds per wall second for the 5 s case, best of {sim['repeat']} interleaved runs "
          "(set-up included), target >= 20:\n")
        w("| case | controller | wall s | x real time |")
        w("|---|---|---:|---:|")
        for r in sim["rows"]:
            w(f"| {r['case']} | {r['controller']} | {r['wall_s_best']:.2f} | {r['realtime_factor']:.2f} |")
        w("\nWhere one tick goes (us per tick, each part of simulate()'s loop timed on its own; "
          "best of the repeats):\n")
        parts = ("plant_measure", "observer_step", "controller_step", "observer_command", "plant_step", "record")
        w("| case | controller | " + " | ".join(p.replace("_", " ") for p in parts) + " | total | set-up ms |")
        w("|---|---|" + "---:|" * (len(parts) + 2))
        for b in sim["breakdown"]:
            pt = b["per_tick_s"]
            w(f"| {b['case']} | {b['controller']} | " + " | ".join(f"{1e6 * pt[p]:.1f}" for p in parts)
              + f" | {1e6 * pt['total']:.1f} | {1e3 * sum(b['setup_s'].values()):.1f} |")
        w("")
    else:
        w("(no results/bench/simulate.json)\n")

    # ----------------------------------------------------------------- issue 12, side by side
    sbs = (stack or {}).get("side_by_side")
    if sbs:
        w("## The node stack against the code before issue 12, side by side\n")
        w("`bench/bench_stack.py` (targets part): each figure run for both trees in one session, "
          "alternating (" + ", ".join(f"{t}: `{p}`" for t, p in sbs["trees"].items()) + "), "
          "ranges over the repeats. Recorded runs (`uam-case`): figures from the recording's DDS "
          "source timestamps (publish_time of /joint_states k and /effort_command k), not the "
          "stack's counters; runs without the recorder: the plant's figures (its end record, or "
          "its log before end records). The outside listener is `bench/listener.py`, which "
          "subscribes as `ros2 topic hz` does (raw, sensor-data QoS). CPU ms per tick: CPU time "
          "of all the stack's processes over the running part / ticks (less sensitive to the "
          "machine's load than wall time).\n")
        for line in sbs["table"]:
            w(line)
        w("")

    # ----------------------------------------------------------------- 2. lockstep
    w("## 2. Lockstep over topics\n")
    if stack:
        w(f"{stack['case']} {stack['controller']}, {stack['duration']:g} s. Speed = simulated s / wall s of "
          "ticks 1..N-1 (after the tick-0 handshake). CPU share = CPU time of the process over the "
          "running part of the run / its wall time (1.0 = one core; the machine has "
          f"{stack['machine']['cores']}).\n")
        w("| processes | recorder | x real time | CPU share per process | messages published |")
        w("|---|---|---:|---|---:|")
        for v in ("lockstep_separate_norec", "lockstep_separate_rec", "lockstep_composed_norec",
                  "lockstep_composed_rec", "lockstep_composed_dds_norec"):
            r = srow(v)
            if not r:
                if "_dds_" not in v:
                    w(f"| {v} | | (failed or not run) | | |")
                continue
            cpu = ", ".join(f"{n} {_f(x, '{:.0%}')}" for n, x in (r.get("cpu_share") or {}).items())
            w(f"| {r['processes']} | {'yes' if r['recorder'] else 'no'} | {_f(r.get('speed'))} | {cpu} | "
              f"{_f(r.get('published_total'), '{:d}')} |")
        w("")
    else:
        w("(no results/bench/stack.json)\n")

    # ----------------------------------------------------------------- 3. realtime
    w("## 3. Realtime at 1 kHz\n")
    if stack:
        w("*on time*: ticks (1..N-1) that the plant stepped with the command stamped with that very "
          "tick (the others held an older command); *within 1 ms*: commands back at the plant within "
          "1 ms of the publication of their state. Latency without the recorder, from the plant's "
          "log: state k published -> command k received by the plant. With the recorder, from the "
          "recording (as `uam-analyze`): publication time of /effort_command k - publication time "
          "of /clock k, so without the delivery back to the plant; no max there.\n")
        w("*x real time*: simulated s / wall s; below 1, periods overran (the plant restarts its "
          "schedule after an overrun), and *on time* then overstates: the target is judged on "
          "*within 1 ms* at about 1x.\n")
        w("| processes | recorder | x real time | on time | missing | overruns | within 1 ms | p50 ms | p99 ms | max ms |")
        w("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
        for v in ("realtime_separate_norec", "realtime_separate_rec", "realtime_composed_norec",
                  "realtime_composed_rec", "realtime_composed_dds_norec"):
            r = srow(v)
            if not r:
                if "_dds_" not in v:
                    w(f"| {v} | | | (failed or not run) | | | | | | |")
                continue
            w(f"| {r['processes']} | {'yes' if r['recorder'] else 'no'} | {_f(r.get('speed'))} | "
              f"{_f(r.get('on_time_share'), '{:.1%}')} | "
              f"{_f(r.get('missing'), '{:d}')} | {_f(r.get('overruns'), '{:d}')} | {_f(r.get('within_1ms'), '{:.1%}')} | "
              f"{_f(r.get('latency_p50_ms'))} | {_f(r.get('latency_p99_ms'))} | {_f(r.get('latency_max_ms'))} |")
        w("")

    # ----------------------------------------------------------------- 4. fractional
    w("## 4. Fractional operators\n")
    if frac:
        s1 = [r for r in frac["rows"] if r["operator"] == "streaming"]
        w(f"Order mu = {frac['order']:g} (1 - r of the tuned FONTSM-DOB), dt = {frac['dt']:g} s. Streaming "
          f"= `FractionalIntegral` ({s1[0]['n_terms']} exponentials + {s1[0]['window_steps']}-sample exact "
          "window), stepped for real through the whole history; full memory = `FullMemoryIntegral`, its "
          "history filled directly, then real steps timed. Streaming and full memory agree to "
          f"{frac['agreement_rel']:.1e} (relative, 20 000 steps). Memory: `memory_nbytes()` (the arrays "
          "each holds), tracemalloc of construction (streaming) or of construction + history (full), and "
          "the process RSS growth since the first streaming step.\n")
        w("| operator | channels | history (samples) | us per step | us per step + Caputo derivative | "
          "memory_nbytes | tracemalloc | RSS growth |")
        w("|---|---:|---:|---:|---:|---:|---:|---:|")
        for r in frac["rows"]:
            w(f"| {r['operator']} | {r['channels']} | {r['history']:,} | {r['us_per_step']:.2f} | "
              f"{_f(r.get('us_per_step_with_caputo'))} | {r['memory_nbytes']:,} | {r['tracemalloc_bytes']:,} | "
              f"{_f(r.get('rss_growth_bytes'), '{:,}')} |")
        w("")
    else:
        w("(no results/bench/fractional.json)\n")

    # ----------------------------------------------------------------- 5. recorder
    w("## 5. The recorder\n")
    if stack:
        w("All topics recorded (`uam-case`: every topic but /parameter_events). Lost = published "
          "(the nodes' `published {...}` lines) - recorded (the MCAP). CPU share of the recorder "
          "process over the running part of the run.\n")
        w("| mode | processes | recorder CPU share | CPU s total | messages published | lost | per topic lost |")
        w("|---|---|---:|---:|---:|---:|---|")
        for v in ("realtime_separate_rec", "realtime_composed_rec", "lockstep_separate_rec", "lockstep_composed_rec"):
            r = srow(v)
            if not r:
                continue
            lost = ", ".join(f"{t} {n}" for t, n in (r.get("lost") or {}).items() if n) or "none"
            w(f"| {r['mode']} | {r['processes']} | {_f((r.get('cpu_share') or {}).get('recorder'), '{:.0%}')} | "
              f"{_f((r.get('cpu_total_s') or {}).get('recorder'))} | {_f(r.get('published_total'), '{:d}')} | "
              f"{_f(r.get('lost_total'), '{:d}')} | {lost} |")
        w("")

    # ----------------------------------------------------------------- 6. start-up
    w("## 6. Start-up\n")
    if stack:
        w("`uam-case --case case2 --controller fontsm_dob --duration 0.5` as a command; wall time from "
          "its start to the recorder's `recording to`, to the plant's `publishing tick 0` (the first "
          "tick), and to `running` (tick 0 answered by the controller).\n")
        w("| processes | -> recorder ready s | -> first tick s | -> running s | whole 0.5 s run s |")
        w("|---|---:|---:|---:|---:|")
        for v in ("startup_separate", "startup_composed"):
            r = srow(v)
            if r:
                w(f"| {r['processes']} | {_f(r.get('to_recorder_ready_s'))} | {_f(r.get('to_first_tick_s'))} | "
                  f"{_f(r.get('to_running_s'))} | {_f(r.get('uam_case_total_s'))} |")
        w("")
    if stack and stack.get("errors"):
        w("Variants that failed in this run:\n")
        for e in stack["errors"]:
            w(f"- {e.splitlines()[0]}")
        w("")

    # ----------------------------------------------------------------- soak
    soaks = [(n, _load(args.results, n)) for n in ("soak", "soak_separate_loaded")]
    soaks = [(n, d) for n, d in soaks if d]
    if soaks:
        w("## Soak (issue 5)\n")
        w("`bench/soak.py` (not in `make bench`: it takes the minutes it says): `uam-case --mode "
          "realtime`, case2 fontsm_dob, recorded, with the resident memory (VmRSS) and CPU time of "
          "every process sampled from /proc; growth = least-squares slope of RSS over the samples "
          "after the first minute. Then the streaming fractional operator stepped as many times "
          "in-process, its held memory before and after.\n")
        for name, d in soaks:
            run = d.get("run") or {}
            w(f"**{d['processes']} processes, {d['minutes']:g} min requested"
              + (", machine loaded by a parallel benchmark" if name.endswith("loaded") else "")
              + f"**: `uam-case` exit {d['launcher_exit']} after {d['wall_s']:.0f} s.\n")
            w("| process | RSS after 1 min | RSS end | RSS max | growth | CPU share |")
            w("|---|---:|---:|---:|---:|---:|")
            for p_, r in d["per_process"].items():
                w(f"| {p_} | {r['rss_mb_start']:.1f} MB | {r['rss_mb_end']:.1f} MB | "
                  f"{r['rss_mb_max']:.1f} MB | {r['rss_mb_per_min']:+.3f} MB/min | "
                  f"{100 * r['cpu_share']:.1f} % |")
            w("")
            if run:
                ticks = run.get("ticks") or 0
                keys = [k for k in ("on_time", "missing", "late", "overruns", "safe_ticks") if k in run]
                w("Run (from the recording): " + ", ".join(
                    f"{k} {run[k]}" for k in ["ticks"] + keys if run.get(k) is not None)
                  + (f"; stepped with their own command {100 * run['on_time'] / max(1, ticks - 1):.2f} %" if ticks and 'on_time' in run else "")
                  + (f"; commands within 1 ms {100 * run['within_1ms']:.1f} %" if run.get('within_1ms') is not None else "")
                  + (f"; {run['speed']:.2f}x real time" if run.get('speed') else "")
                  + (f"; messages published {sum(run['published'].values())}, recorded "
                     f"{sum(run['recorded'].get(t, 0) for t in run['published'])}"
                     if run.get("published") and run.get("recorded") else "") + ".\n")
            if name == "soak":
                hist = ROOT / "bench" / "soak_notes.md"
                if hist.is_file():
                    w(hist.read_text())
            fr = d.get("fractional")
            if fr:
                w(f"Streaming fractional operator, {fr['steps']:,} steps: holds {fr['held_bytes_start']:,} B "
                  f"at the start and {fr['held_bytes_end']:,} B at the end (net allocation over the steps "
                  f"{fr['net_allocated_bytes']:,} B, tracemalloc, the first-call caches included).\n")

    # ----------------------------------------------------------------- profiles
    w("## Profiles\n")
    w("`bench/profile_hot.py` (pyinstrument and py-spy from PyPI; `make bench` installs them). "
      "Full text: [simulate, pyinstrument call tree](profiles/simulate_pyinstrument.txt), "
      "[simulate, py-spy](profiles/simulate_pyspy.txt), "
      "[composed lockstep run, py-spy](profiles/composed_lockstep_pyspy.txt), "
      "[separate processes, py-spy per node](profiles/separate_lockstep_pyspy.txt).\n")
    w("In-process `simulate(case2, fontsm_dob)` (py-spy, 1 kHz sampling):\n")
    w(_profile_part(ROOT / "docs" / "profiles" / "simulate_pyspy.txt"))
    w("Composed lockstep run (py-spy, 500 Hz, samples of the spin loop; a sample counts for the "
      "innermost frame of a known layer), messages between the nodes handed over in-process "
      "(the default):\n")
    w(_profile_part(ROOT / "docs" / "profiles" / "composed_lockstep_pyspy.txt"))
    dds = ROOT / "docs" / "profiles" / "composed_lockstep_dds_pyspy.txt"
    if dds.is_file():
        w("The same with `--no-intra-process` (every message between the nodes over DDS, "
          "[full text](profiles/composed_lockstep_dds_pyspy.txt)):\n")
        w(_profile_part(dds))

    w("Lockstep with separate processes, no recorder (py-spy, 200 Hz, on the four node processes "
      "at once; py-spy leaves idle samples out, so the samples give how busy each process was; "
      "the parts are shares of its busy time, "
      "[full text](profiles/separate_lockstep_pyspy.txt)):\n")
    w(_separate_part(ROOT / "docs" / "profiles" / "separate_lockstep_pyspy.txt"))

    notes = ROOT / "bench" / "benchmarks_notes.md"
    if notes.is_file():
        w(notes.read_text())

    w("## Closing note: each figure next to its target\n")
    for fig, tgt, val, ok in summary:
        w(f"- {fig}: **{val}** (target {tgt}) - {_met(ok)}.")
    if stack:
        r = srow("realtime_separate_norec") or srow("realtime_separate_rec")
        w(f"- realtime 1 kHz, separate processes (no target): on time {_f(r.get('on_time_share'), '{:.1%}')}, "
          f"latency p50 {_f(r.get('latency_p50_ms'))} ms, p99 {_f(r.get('latency_p99_ms'))} ms.")
        rr = srow("realtime_composed_rec")
        w(f"- recorder at 1 kHz, composed (no target): CPU {_f((rr.get('cpu_share') or {}).get('recorder'), '{:.0%}')} "
          f"of a core, {_f(rr.get('lost_total'), '{:d}')} of {_f(rr.get('published_total'), '{:d}')} messages lost.")
        su = srow("startup_separate")
        sc = srow("startup_composed")
        w(f"- start-up, `uam-case` to the first tick (no target): separate {_f(su.get('to_first_tick_s'))} s, "
          f"composed {_f(sc.get('to_first_tick_s'))} s.")
    w("")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(out))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
