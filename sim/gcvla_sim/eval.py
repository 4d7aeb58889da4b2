"""gcvla-eval: the fixed-initial-state closed-loop evaluation.

suites x tasks x initial states x ablations, each episode run to success
or its step limit, E episodes at a time in threads sharing one
PolicyClient (so the server batches them). Prints the paper's table shape
(rows: tasks grouped by suite, then suite means and the mean over suites;
columns: ablations; entries: success % with a 95 % Wilson interval) and
writes a results JSON with every episode.

    python3 -m gcvla_sim.eval --address 127.0.0.1:50051 \\
        --suites tabletop,clutter --initial_states 50 \\
        --episodes_in_parallel 5 --ablations router,off --out results.json
    python3 -m gcvla_sim.eval --expert --out expert.json   # no server
"""

import argparse
import datetime
import json
import os
import queue
import sys
import threading
import time

import numpy as np

from . import __version__, stats
from .rollout import (ABLATIONS, EpisodeSpec, ExpertPolicy, ServerPolicy,
                      parse_ablation)
from .tasks import (HELD_OUT_SEED, MAX_STEPS, PROTOCOL_SEED, SUITES,
                    all_tasks, cohort_digest)
from .worlds import WORLDS

RESULTS_FORMAT = "gcvla-sim-eval/1"


# ---- protocol ----------------------------------------------------------------

def build_specs(tasks, initial_states, ablations, max_steps, seed,
                id_tag=""):
    """Episode order: task, initial state, ablation (so a partial run is
    balanced across ablations)."""
    return [EpisodeSpec(task=t, initial_state=i, ablation=name,
                        options=dict(options), max_steps=max_steps, seed=seed,
                        id_tag=id_tag)
            for t in tasks for i in range(initial_states)
            for name, options in ablations]


def protocol_description(args, tasks, ablations):
    suites = {}
    for t in tasks:
        suites.setdefault(t.suite, []).append(t.name)
    return {
        "world": args.world,
        "suites": suites,
        "instructions": {t.task_id: t.instruction for t in tasks},
        "initial_states": args.initial_states,
        "initial_state_seed": args.seed,
        "initial_states_sha256": cohort_digest(tasks, args.initial_states,
                                               args.seed),
        "max_steps": ({t.task_id: t.max_steps for t in tasks}
                      if args.max_steps is None else args.max_steps),
        "episodes_in_parallel": args.episodes_in_parallel,
        "actions_per_chunk": args.actions_per_chunk,
        "ablations": dict(ablations),
        "image_encoding": args.image_encoding,
        "stream": args.stream,
        "interval": "Wilson score, 95 %",
        "x0_seed": "server default: sha256(episode_id, step); episode_id = "
                   "gcvla-sim/<seed>/<suite>/<task>/<initial state>, shared "
                   "by every ablation",
        "episode_id_tag": args.episode_id_tag,
    }


# ---- running -----------------------------------------------------------------

class Progress:
    """Counts finished episodes; writes one progress line to stderr
    (rewritten in place on a terminal, every 15 s otherwise). Thread-safe."""

    def __init__(self, total, enabled=True, stream=None):
        self.total = total
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.tty = self.stream.isatty()
        self.lock = threading.Lock()
        self.done = 0
        self.successes = 0
        self.replans = 0
        self.start = time.monotonic()
        self._last_write = 0.0

    def add(self, record):
        with self.lock:
            self.done += 1
            self.successes += int(record.success)
            self.replans += record.replans

    def line(self):
        with self.lock:
            done, ok, replans = self.done, self.successes, self.replans
        elapsed = time.monotonic() - self.start
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else float("nan")
        width = 24
        filled = int(width * done / max(self.total, 1))
        eta_text = "--" if eta != eta else _duration(eta)
        return (f"[{'#' * filled}{'.' * (width - filled)}] {done}/"
                f"{self.total} episodes, {ok} successes, {rate:.2f} ep/s, "
                f"{replans / max(elapsed, 1e-9):.1f} replans/s, elapsed "
                f"{_duration(elapsed)}, eta {eta_text}")

    def write(self, final=False):
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line() + ("\n" if final else ""))
        elif final or now - self._last_write >= 15.0:
            self.stream.write(self.line() + "\n")
            self._last_write = now
        self.stream.flush()


def _duration(seconds):
    seconds = int(round(seconds))
    return f"{seconds // 60}m{seconds % 60:02d}s"


def run_episodes(policy, specs, parallel, progress):
    """Runs specs on `parallel` threads. -> (records in spec order, errors
    [(spec, exception)]). The first error stops new episodes from
    starting."""
    jobs = queue.Queue()
    for i, spec in enumerate(specs):
        jobs.put((i, spec))
    records = [None] * len(specs)
    errors = []
    stop = threading.Event()

    def worker():
        while not stop.is_set():
            try:
                i, spec = jobs.get_nowait()
            except queue.Empty:
                return
            try:
                records[i] = policy.run(spec)
                progress.add(records[i])
            except Exception as e:  # reported with its episode, below
                errors.append((spec, e))
                stop.set()

    threads = [threading.Thread(target=worker, name=f"episode-{k}")
               for k in range(max(1, parallel))]
    for t in threads:
        t.start()
    try:
        while any(t.is_alive() for t in threads):
            progress.write()
            time.sleep(0.25)
    except KeyboardInterrupt:
        stop.set()
        for t in threads:
            t.join()
        raise
    for t in threads:
        t.join()
    progress.write(final=True)
    return records, errors


# ---- tables ------------------------------------------------------------------

def _cell(successes, episodes, rate=None):
    low, high = stats.wilson_interval(successes, episodes)
    return {"successes": successes, "episodes": episodes,
            "rate": successes / episodes if rate is None else rate,
            "ci95": [low, high]}


def aggregate(records, tasks, ablation_names):
    """The results table: per task, per suite (mean of its task rates), and
    the mean over suites; every cell per ablation. Intervals are Wilson on
    the cell's pooled episodes (for the suite and overall rows this is the
    interval of the unweighted mean whenever the tasks have equal episode
    counts, as in the fixed-initial-state protocol)."""
    by_cell = {}
    for r in records:
        by_cell.setdefault((r.suite, r.task, r.ablation), []).append(r)
    rows, suites = [], {}
    for t in tasks:
        cells = {}
        for a in ablation_names:
            rs = by_cell.get((t.suite, t.name, a), [])
            cell = _cell(sum(r.success for r in rs), len(rs))
            replans = sum(r.replans for r in rs)
            cell["mean_steps"] = float(np.mean([r.steps for r in rs])) \
                if rs else 0.0
            cell["replans"] = replans
            cell["router_interventions"] = sum(r.router_interventions
                                               for r in rs)
            cells[a] = cell
        rows.append({"suite": t.suite, "task": t.name, "family": t.family,
                     "instruction": t.instruction, "cells": cells})
        suites.setdefault(t.suite, []).append(cells)
    suite_rows = []
    for suite, task_cells in suites.items():
        cells = {}
        for a in ablation_names:
            k = sum(c[a]["successes"] for c in task_cells)
            n = sum(c[a]["episodes"] for c in task_cells)
            rate = float(np.mean([c[a]["rate"] for c in task_cells]))
            cells[a] = _cell(k, n, rate)
        suite_rows.append({"suite": suite, "cells": cells})
    overall = {}
    for a in ablation_names:
        k = sum(s["cells"][a]["successes"] for s in suite_rows)
        n = sum(s["cells"][a]["episodes"] for s in suite_rows)
        rate = float(np.mean([s["cells"][a]["rate"] for s in suite_rows]))
        overall[a] = _cell(k, n, rate)
    return {"columns": list(ablation_names), "tasks": rows,
            "suites": suite_rows, "mean_over_suites": {"cells": overall}}


def paired_comparisons(records, ablation_names):
    """Each ablation against the first, paired by (task, initial state):
    the difference in success and the exact McNemar p-value."""
    if len(ablation_names) < 2:
        return []
    outcome = {(r.suite, r.task, r.initial_state, r.ablation): r.success
               for r in records}
    base = ablation_names[0]
    keys = sorted({k[:3] for k in outcome})
    out = []
    for a in ablation_names[1:]:
        pairs = [(outcome[k + (base,)], outcome[k + (a,)]) for k in keys
                 if k + (base,) in outcome and k + (a,) in outcome]
        only_base = sum(1 for x, y in pairs if x and not y)
        only_this = sum(1 for x, y in pairs if y and not x)
        out.append({"baseline": base, "ablation": a, "pairs": len(pairs),
                    "baseline_only": only_base, "ablation_only": only_this,
                    "delta_pp": 100.0 * (only_this - only_base) /
                    max(len(pairs), 1),
                    "mcnemar_exact_p": stats.mcnemar_exact_p(only_base,
                                                             only_this)})
    return out


def _pct(cell):
    lo, hi = cell["ci95"]
    return f"{100 * cell['rate']:5.1f} [{100 * lo:5.1f},{100 * hi:5.1f}]"


def format_table(table):
    """Plain-text table: success % [95 % Wilson interval]."""
    cols = table["columns"]
    name_w = max([len("mean over suites")] +
                 [len(r["task"]) + 2 for r in table["tasks"]])
    col_w = max(19, *(len(c) for c in cols))
    lines = [f"{'task':<{name_w}}" + "".join(f"  {c:>{col_w}}" for c in cols)]
    suite_rows = {s["suite"]: s for s in table["suites"]}
    current = None
    for row in table["tasks"]:
        if row["suite"] != current:
            if current is not None:
                lines.append(_text_row("  suite mean", suite_rows[current],
                                       cols, name_w, col_w))
            current = row["suite"]
            lines.append(current)
        lines.append(_text_row("  " + row["task"], row, cols, name_w, col_w))
    if current is not None:
        lines.append(_text_row("  suite mean", suite_rows[current], cols,
                               name_w, col_w))
    lines.append(_text_row("mean over suites", table["mean_over_suites"],
                           cols, name_w, col_w))
    return "\n".join(lines)


def _text_row(label, row, cols, name_w, col_w):
    return f"{label:<{name_w}}" + "".join(
        f"  {_pct(row['cells'][c]):>{col_w}}" for c in cols)


def format_markdown(table):
    """The same table as Markdown (for docs/EVAL.md)."""
    cols = table["columns"]

    def cells(row):
        return " | ".join(
            f"{100 * row['cells'][c]['rate']:.1f} "
            f"[{100 * row['cells'][c]['ci95'][0]:.1f}, "
            f"{100 * row['cells'][c]['ci95'][1]:.1f}]" for c in cols)

    lines = ["| suite | task | " + " | ".join(cols) + " |",
             "|---|---|" + "---|" * len(cols)]
    for suite in table["suites"]:
        for row in table["tasks"]:
            if row["suite"] == suite["suite"]:
                lines.append(f"| {row['suite']} | {row['task']} | "
                             f"{cells(row)} |")
        lines.append(f"| {suite['suite']} | **suite mean** | "
                     f"{cells(suite)} |")
    lines.append(f"| all | **mean over suites** | "
                 f"{cells(table['mean_over_suites'])} |")
    return "\n".join(lines)


def timing_summary(records, wall_s):
    latencies = [x for r in records for x in r.replan_latency_ms]
    batches = [x for r in records for x in r.batch_sizes]
    replans = sum(r.replans for r in records)
    ticks = sum(r.steps for r in records)
    out = {"wall_s": round(wall_s, 3), "episodes": len(records),
           "ticks": ticks, "replans": replans,
           "episodes_per_s": len(records) / wall_s if wall_s else 0.0,
           "ticks_per_s": ticks / wall_s if wall_s else 0.0,
           "replans_per_s": replans / wall_s if wall_s else 0.0}
    if latencies:
        out["replan_latency_ms"] = {
            "p50": float(np.percentile(latencies, 50)),
            "p95": float(np.percentile(latencies, 95)),
            "max": float(np.max(latencies))}
        out["server_batch_size_mean"] = float(np.mean(batches))
    return out


# ---- main --------------------------------------------------------------------

def parse_args(argv):
    p = argparse.ArgumentParser(
        prog="gcvla-eval", description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="ablation presets: " + "; ".join(
            f"{k} = " + ", ".join(f"{o}:{v}" for o, v in opts.items())
            for k, opts in ABLATIONS.items()) +
        ". Custom: NAME=key:value+key:value.")
    p.add_argument("--address", default="127.0.0.1:50051",
                   help="gcvla_server (or a load balancer) host:port")
    p.add_argument("--suites", default=",".join(SUITES),
                   help=f"comma-separated, of {', '.join(SUITES)}")
    p.add_argument("--tasks", default="",
                   help="only these task names (comma-separated)")
    p.add_argument("--initial_states", type=int, default=50,
                   help="per task: the first N of its fixed cohort")
    p.add_argument("--seed", type=int, default=PROTOCOL_SEED,
                   help=f"initial-state cohort ({PROTOCOL_SEED}: the "
                   f"protocol; {HELD_OUT_SEED}: gcvla_sim.train's "
                   "demonstrations; 3000: its tuning evaluation and the "
                   "Stage-4 collection)")
    p.add_argument("--episodes_in_parallel", type=int, default=5,
                   help="episodes in flight (the paper's batch is 5)")
    p.add_argument("--max_steps", type=int, default=None,
                   help="step limit for every task (default per family: " +
                   ", ".join(f"{k} {v}" for k, v in MAX_STEPS.items()) + ")")
    p.add_argument("--actions_per_chunk", type=int, default=5,
                   help="actions executed from each chunk before a replan")
    p.add_argument("--ablations", default="router",
                   help="comma-separated presets or NAME=key:value+...; "
                   "the first is the baseline of the paired comparisons")
    p.add_argument("--image_encoding", default="rgb8",
                   choices=("rgb8", "jpeg", "png"))
    p.add_argument("--stream", action="store_true",
                   help="one StreamActions stream per episode")
    p.add_argument("--timeout_s", type=float, default=60.0,
                   help="deadline per server call, retries included")
    p.add_argument("--report_outcomes", action="store_true",
                   help="ReportOutcome(episode id, success) after each "
                   "episode: Stage-4 collection against a server with "
                   "--rollout_log_dir")
    p.add_argument("--world", choices=WORLDS, default="kinematic",
                   help="kinematic (numpy rules, the default) or mujoco "
                   "(contact physics; needs gcvla_mujoco, sim/mujoco)")
    p.add_argument("--episode_id_tag", default="",
                   help="appended to every episode id (/TAG): keeps a "
                   "Stage-4 collection's base-policy and intervention "
                   "rollouts of one state apart in the rollout log")
    p.add_argument("--expert", action="store_true",
                   help="run the scripted expert instead of the server")
    p.add_argument("--out", default="", help="results JSON path")
    p.add_argument("--plot", default="", help="bar chart path (.png/.svg)")
    p.add_argument("--markdown", action="store_true",
                   help="also print the table as Markdown")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    args = p.parse_args(argv)
    if args.initial_states < 1 or args.episodes_in_parallel < 1 or \
            args.actions_per_chunk < 1:
        p.error("--initial_states, --episodes_in_parallel and "
                "--actions_per_chunk must be >= 1")
    if args.max_steps is not None and args.max_steps < 1:
        p.error(f"--max_steps={args.max_steps} must be >= 1")
    return args, p


def _select_tasks(args, parser):
    try:
        tasks = all_tasks([s for s in args.suites.split(",") if s])
    except KeyError as e:
        parser.error(str(e.args[0]))
    if args.tasks:
        wanted = set(args.tasks.split(","))
        unknown = wanted - {t.name for t in tasks}
        if unknown:
            parser.error(f"--tasks: no task {sorted(unknown)} in the "
                         f"selected suites; they have "
                         f"{[t.name for t in tasks]}")
        tasks = [t for t in tasks if t.name in wanted]
    return tasks


def _make_policy(args):
    if args.expert:
        return ExpertPolicy(args.world), None
    from gcvla_client import PolicyClient
    client = PolicyClient(args.address, timeout=args.timeout_s)
    return ServerPolicy(client, args.actions_per_chunk, args.image_encoding,
                        args.stream,
                        report_outcomes=args.report_outcomes,
                        world=args.world), client


def main(argv=None):
    args, parser = parse_args(argv)
    tasks = _select_tasks(args, parser)
    if args.expert:
        ablations = [("expert", {})]
    else:
        try:
            ablations = [parse_ablation(a) for a in args.ablations.split(",")
                         if a]
        except ValueError as e:
            parser.error(str(e))
        names = [n for n, _ in ablations]
        if len(set(names)) != len(names):
            parser.error(f"--ablations: repeated name in {names}")
    try:
        policy, client = _make_policy(args)
        model = policy.describe()
    except Exception as e:  # no server, or a package the sim cannot drive
        print(f"gcvla-eval: cannot use the policy at {args.address}: {e}",
              file=sys.stderr)
        return 2
    specs = build_specs(tasks, args.initial_states, ablations,
                        args.max_steps, args.seed, args.episode_id_tag)
    protocol = protocol_description(args, tasks, ablations)
    who = ("scripted expert" if args.expert else
           f"model {model['config_name']} {model['fingerprint'][:19]}... at "
           f"{args.address}")
    print(f"gcvla-eval: {who}; {len(protocol['suites'])} suites, "
          f"{len(tasks)} tasks x {args.initial_states} initial states (seed "
          f"{args.seed}) x {len(ablations)} ablations = {len(specs)} "
          f"episodes, {args.episodes_in_parallel} in parallel", flush=True)
    started = datetime.datetime.now(datetime.timezone.utc)
    progress = Progress(len(specs), enabled=not args.quiet)
    load_before = os.getloadavg()
    start = time.monotonic()
    records, errors = run_episodes(policy, specs, args.episodes_in_parallel,
                                   progress)
    wall_s = time.monotonic() - start
    if client is not None:
        client.close()
    if errors:
        for spec, e in errors:
            print(f"gcvla-eval: episode {spec.episode_id} ({spec.ablation}) "
                  f"failed: {type(e).__name__}: {e}", file=sys.stderr)
        print("gcvla-eval: stopped; no results written", file=sys.stderr)
        return 1
    names = [n for n, _ in ablations]
    table = aggregate(records, tasks, names)
    comparisons = paired_comparisons(records, names)
    timings = timing_summary(records, wall_s)
    timings["started_at"] = started.isoformat(timespec="seconds")
    # What else ran on the machine: 1-, 5- and 15-minute load averages.
    timings["cpus"] = os.cpu_count()
    timings["load_average_before"] = [round(x, 2) for x in load_before]
    timings["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    print("success % [95 % Wilson interval]")
    print(format_table(table))
    if args.markdown:
        print()
        print(format_markdown(table))
    _print_footer(table, comparisons, timings)
    results = {"format": RESULTS_FORMAT, "gcvla_sim_version": __version__,
               "model": model, "protocol": protocol, "timings": timings,
               "table": table, "comparisons": comparisons,
               "episodes": [r.to_json() for r in records]}
    if args.out:
        with open(args.out, "w") as f:
            f.write(results_json(results))
        print(f"results: {args.out}")
    if args.plot:
        from . import plot
        plot.plot_results([results], args.plot)
        print(f"plot: {args.plot}")
    return 0


def results_json(results):
    """Indented JSON with one compact line per episode record."""
    head = dict(results, episodes="@EPISODES@")
    episodes = ",\n  ".join(json.dumps(e, separators=(",", ":"))
                            for e in results["episodes"])
    return json.dumps(head, indent=1).replace(
        '"@EPISODES@"', "[\n  " + episodes + "\n ]") + "\n"


def _print_footer(table, comparisons, timings):
    for c in comparisons:
        print(f"{c['ablation']} vs {c['baseline']}: {c['delta_pp']:+.1f} pp "
              f"over {c['pairs']} paired episodes ({c['baseline_only']} only "
              f"{c['baseline']}, {c['ablation_only']} only {c['ablation']}; "
              f"exact McNemar p = {c['mcnemar_exact_p']:.3g})")
    for a in table["columns"]:
        replans = sum(r["cells"][a]["replans"] for r in table["tasks"])
        if replans:
            hits = sum(r["cells"][a]["router_interventions"]
                       for r in table["tasks"])
            print(f"{a}: GCRF intervened on {hits}/{replans} replans "
                  f"({100 * hits / replans:.1f} %)")
    line = (f"wall {timings['wall_s']:.1f} s: {timings['episodes']} "
            f"episodes, {timings['ticks']} ticks, {timings['replans']} "
            f"replans ({timings['replans_per_s']:.1f}/s)")
    if "replan_latency_ms" in timings:
        lat = timings["replan_latency_ms"]
        line += (f", replan latency p50 {lat['p50']:.0f} ms p95 "
                 f"{lat['p95']:.0f} ms, mean server batch "
                 f"{timings['server_batch_size_mean']:.1f}")
    print(line)


if __name__ == "__main__":
    sys.exit(main())
