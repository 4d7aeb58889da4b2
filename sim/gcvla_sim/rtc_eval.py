"""gcvla-rtc-eval: chunked execution under inference delay, in the
simulator (issue #26, "Evaluation").

Every episode runs gcvla_client's RealTimeChunkExecutor in its
deterministic mode: a request starts once s = --execution_horizon actions
of the current chunk have run, the world is paused while the server
computes, and the answer takes over d ticks later, while the world keeps
executing the old chunk's next d actions (a simulated inference delay of
d control steps). Results therefore do not depend on the machine's load.
Execution modes (--modes):

- sync: the world paused during inference, d = 0 (the reference; replan
  every s ticks, as gcvla-eval's actions_per_chunk = s).
- naive: RTC off, the new chunk taken at row d (naive asynchronous).
- blend: RTC off, the overlap averaged, 0.7 new + 0.3 old (LeRobot's
  async-inference `weighted_average`).
- rtc_hard: RTC_MODE_GUIDED_HARD (weights 1 for i < d, else 0).
- rtc_guided:B: RTC_MODE_GUIDED with beta = B (rtc_guided: the package's).
- rtc_prefix: RTC_MODE_PREFIX (training-time RTC): only on a package whose
  config.json sets rtc.prefix_trained; cells with d above its
  rtc.prefix_max_delay_steps are left out (and listed in the JSON).

Per cell (mode, d): success with a 95 % Wilson interval, ticks to
success, the largest action discontinuity at chunk switches against the
same at the other ticks, and mean jerk (smoothness.py). Every episode of a
task's initial state uses the same episode id in every cell, so every cell
sees the same x_0 at the same replan.

    python3 -m gcvla_sim.rtc_eval --package sim/packages/tiny-sim-reach \\
        --server_binary build/server/gcvla_server --initial_states 25 \\
        --out docs/eval/rtc_reach.json        # prints the Markdown tables
    python3 -m gcvla_sim.rtc_eval --address 127.0.0.1:50051 ...   # a server
    python3 -m gcvla_sim.rtc_eval --tables docs/eval/rtc_reach.json
"""

import argparse
import contextlib
import dataclasses
import datetime
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from typing import List, Optional

import numpy as np

from gcvla_client import PolicyClient, RealTimeChunkExecutor

from . import __version__, smoothness, stats
from .eval import Progress, results_json, run_episodes
from .rollout import EpisodeSpec, _LazyViews, simulator_arm, state_vector
from .tasks import PROTOCOL_SEED, all_tasks
from .worlds import WORLDS, start_episode, world_views

RESULTS_FORMAT = "gcvla-sim-rtc-eval/1"
BLEND_NEW_WEIGHT = 0.7  # LeRobot's weighted_average: 0.3 old + 0.7 new
DEFAULT_MODES = ("sync,naive,blend,rtc_hard,rtc_guided:1,rtc_guided:5,"
                 "rtc_guided:10")


@dataclasses.dataclass(frozen=True)
class ExecutionMode:
    name: str
    rtc_mode: str = "off"  # gcvla_client.RTC_MODES
    merge: str = "switch"  # or "blend"
    max_guidance_weight: float = 0.0  # 0: the package default
    paused: bool = False  # sync: d is 0 whatever the cell's delay


def parse_mode(text):
    """A mode name of the module docstring -> ExecutionMode."""
    name, _, arg = text.partition(":")
    fixed = {"sync": ExecutionMode("sync", paused=True),
             "naive": ExecutionMode("naive"),
             "blend": ExecutionMode("blend", merge="blend"),
             "rtc_hard": ExecutionMode("rtc_hard", "guided_hard"),
             "rtc_prefix": ExecutionMode("rtc_prefix", "prefix")}
    if name in fixed and not arg:
        return fixed[name]
    if name == "rtc_guided":
        try:
            beta = float(arg) if arg else 0.0
        except ValueError:
            raise ValueError(f"mode {text!r}: beta {arg!r} is not a "
                             "number") from None
        if not (np.isfinite(beta) and beta >= 0):
            raise ValueError(f"mode {text!r}: beta must be finite and >= 0")
        label = f"rtc_guided_b{arg}" if arg else "rtc_guided"
        return ExecutionMode(label, "guided", max_guidance_weight=beta)
    raise ValueError(f"mode {text!r}: modes are sync, naive, blend, "
                     "rtc_hard, rtc_guided[:BETA], rtc_prefix")


@dataclasses.dataclass(frozen=True)
class RtcSpec:
    """One episode of one cell."""
    episode: EpisodeSpec
    mode: ExecutionMode
    delay_steps: int

    @property
    def episode_id(self):
        return self.episode.episode_id

    @property
    def ablation(self):
        return cell_name(self.mode, self.delay_steps)


def cell_name(mode, delay_steps):
    return mode.name if mode.paused else f"{mode.name}/d{delay_steps}"


@dataclasses.dataclass
class RtcRecord:
    task: str
    initial_state: int
    mode: str
    delay_steps: int
    episode_id: str
    success: bool
    steps: int  # ticks executed
    replans: int
    switch_jump: Optional[float]  # largest step change at switch ticks
    other_jump: Optional[float]  # ... at the other ticks
    mean_jerk: float
    switch_step_mean: Optional[float] = None  # mean step change at switches
    other_step_mean: Optional[float] = None  # ... at the other ticks
    rtc_applied: int = 0  # replans with RtcDiagnostics.applied
    prefix_max_abs_error: float = 0.0  # the largest over the episode
    switch_ticks: List[int] = dataclasses.field(default_factory=list)

    def to_json(self):
        d = dataclasses.asdict(self)
        for key in ("switch_jump", "other_jump", "mean_jerk",
                    "switch_step_mean", "other_step_mean",
                    "prefix_max_abs_error"):
            if d[key] is not None:
                d[key] = round(d[key], 6)
        return d


def make_executor(episode, mode, delay_steps, execution_horizon, **layout):
    """The deterministic executor of one cell: d ticks of delay (0 for a
    paused mode), the mode's RTC options and merge."""
    return RealTimeChunkExecutor(
        episode, execution_horizon, rtc_mode=mode.rtc_mode,
        max_guidance_weight=mode.max_guidance_weight,
        delay_steps=0 if mode.paused else delay_steps, merge=mode.merge,
        blend_new_weight=BLEND_NEW_WEIGHT, **layout)


class RtcPolicy:
    """gcvla_server through one shared PolicyClient, each episode under a
    RealTimeChunkExecutor in its deterministic mode."""

    def __init__(self, client, execution_horizon=5, world="kinematic",
                 stream=False, image_encoding="rgb8"):
        self.client = client
        self.info = client.model_info()
        self.execution_horizon = execution_horizon
        self.world = world
        self.stream = stream
        self.image_encoding = image_encoding
        self.arm = simulator_arm(self.info)
        self.views = [v for v in world_views(world)
                      if v in self.info.camera_slots]

    def describe(self):
        i = self.info
        return {"policy": "server", "address": self.client.address,
                "config_name": i.config_name, "fingerprint": i.fingerprint,
                "action_horizon": i.action_horizon,
                "rtc": i.config.get("rtc", {}),
                "views_sent": list(self.views)}

    def run(self, spec):
        e = spec.episode
        sim = start_episode(self.world, e.task, e.initial_state, e.seed)
        episode = self.client.episode(
            e.episode_id, stream=self.stream, instruction=e.task.instruction,
            image_encoding=self.image_encoding, diagnostics="summary",
            **e.options)
        mode = spec.mode
        executor = make_executor(episode, mode, spec.delay_steps,
                                 self.execution_horizon, layout="single_arm",
                                 arm=self.arm)
        actions, switches = [], []
        success, applied, prefix_error = False, 0, 0.0
        try:
            for t in range(e.step_limit):
                views = _LazyViews(sim, self.info.image_size, self.views)
                before = executor.replans
                action = executor.act(views, state_vector(
                    sim, self.info.state_dim))
                if executor.replans != before and \
                        executor.last_result.rtc.applied:
                    applied += 1
                    prefix_error = max(
                        prefix_error,
                        executor.last_result.rtc.prefix_max_abs_error)
                if executor.last_tick.switched:
                    switches.append(t)
                actions.append(np.array(action, np.float64))
                sim.step(action)
                if sim.success():
                    success = True
                    break
        finally:
            executor.close()
            episode.close()
        switch_jump, other_jump = smoothness.discontinuity(actions, switches)
        switch_mean, other_mean = smoothness.discontinuity(
            actions, switches, reduce=np.mean)
        return RtcRecord(
            task=e.task.task_id, initial_state=e.initial_state,
            mode=mode.name, delay_steps=0 if mode.paused else
            spec.delay_steps, episode_id=e.episode_id, success=success,
            steps=len(actions), replans=executor.replans,
            switch_jump=switch_jump, other_jump=other_jump,
            mean_jerk=smoothness.mean_jerk(actions),
            switch_step_mean=switch_mean, other_step_mean=other_mean,
            rtc_applied=applied,
            prefix_max_abs_error=prefix_error, switch_ticks=switches)


# ---- cells -------------------------------------------------------------------

def build_specs(tasks, initial_states, modes, delays, seed, options,
                skip=()):
    """Task, initial state, then every cell (a partial run stays balanced).
    A paused mode runs once (d = 0); `skip` holds (mode name, d) left
    out."""
    cells = []
    for mode in modes:
        for d in ([0] if mode.paused else delays):
            if (mode.name, d) not in skip:
                cells.append((mode, d))
    return [RtcSpec(EpisodeSpec(task=t, initial_state=i, ablation="rtc",
                                options=dict(options), seed=seed), mode, d)
            for t in tasks for i in range(initial_states)
            for mode, d in cells]


def _mean(values):
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def _max(values):
    values = [v for v in values if v is not None]
    return float(np.max(values)) if values else None


def summarize_cell(records):
    """One cell's measures from its episode records."""
    k, n = sum(r.success for r in records), len(records)
    low, high = stats.wilson_interval(k, n)
    ticks = [r.steps for r in records if r.success]
    switch = _mean([r.switch_jump for r in records])
    other = _mean([r.other_jump for r in records])
    return {
        "successes": k, "episodes": n, "rate": k / n if n else 0.0,
        "ci95": [low, high],
        "ticks_to_success_mean": float(np.mean(ticks)) if ticks else None,
        "ticks_to_success_median": float(np.median(ticks)) if ticks
        else None,
        # Per episode the largest step change at switch ticks (resp. the
        # others); the cell's mean and max of those.
        "switch_jump_mean": switch,
        "switch_jump_max": _max([r.switch_jump for r in records]),
        "other_jump_mean": other,
        "other_jump_max": _max([r.other_jump for r in records]),
        "switch_to_other_ratio": (switch / other if switch is not None and
                                  other else None),
        # The mean step change at switch ticks (resp. the others) per
        # episode, averaged over the cell's episodes.
        "switch_step_mean": _mean([r.switch_step_mean for r in records]),
        "other_step_mean": _mean([r.other_step_mean for r in records]),
        "mean_jerk": _mean([r.mean_jerk for r in records]),
        "replans": sum(r.replans for r in records),
        "rtc_applied": sum(r.rtc_applied for r in records),
        "prefix_max_abs_error_max": _max([r.prefix_max_abs_error
                                          for r in records]),
    }


def paired_against(records, reference):
    """Success against the reference cell's, paired by (task, initial
    state): the discordant counts and the exact McNemar p-value."""
    ref = {(r.task, r.initial_state): r.success for r in reference}
    pairs = [(ref[(r.task, r.initial_state)], r.success) for r in records
             if (r.task, r.initial_state) in ref]
    only_ref = sum(1 for a, b in pairs if a and not b)
    only_this = sum(1 for a, b in pairs if b and not a)
    return {"pairs": len(pairs), "reference_only": only_ref,
            "cell_only": only_this,
            "mcnemar_exact_p": stats.mcnemar_exact_p(only_ref, only_this)}


def aggregate(records, modes, delays):
    """-> [{"mode", "delay_steps", "paused", measures..., "vs_sync"}] in
    mode order; vs_sync: success paired against the first paused mode's
    cell (when one ran)."""
    by_cell = {}
    for r in records:
        by_cell.setdefault((r.mode, r.delay_steps), []).append(r)
    paused = [m for m in modes if m.paused]
    reference = by_cell.get((paused[0].name, 0)) if paused else None
    cells = []
    for mode in modes:
        for d in ([0] if mode.paused else delays):
            rs = by_cell.get((mode.name, d))
            if rs:
                cell = {"mode": mode.name, "delay_steps": d,
                        "paused": mode.paused, **summarize_cell(rs)}
                if reference and not mode.paused:
                    cell["vs_sync"] = paired_against(rs, reference)
                cells.append(cell)
    return cells


def _fmt(x, digits=4):
    return "–" if x is None else f"{x:.{digits}f}"


def format_markdown(cells, delays):
    """Four tables (rows: modes; columns: d): success k/n [Wilson 95 %] and
    mean ticks to success; the switch jump / other-tick jump (means of the
    per-episode maxima); the same with per-episode means; mean jerk."""
    modes = list(dict.fromkeys(c["mode"] for c in cells))
    at = {(c["mode"], c["delay_steps"]): c for c in cells}

    def row(mode, text):
        paused = at.get((mode, 0), {}).get("paused", False)
        if paused:
            return (f"| {mode} (world paused) | " +
                    " | ".join([text(at[(mode, 0)])] * len(delays)) + " |")
        return f"| {mode} | " + " | ".join(
            text(at[(mode, d)]) if (mode, d) in at else "–"
            for d in delays) + " |"

    head = "| execution | " + " | ".join(f"d = {d}" for d in delays) + " |"
    rule = "|---|" + "---|" * len(delays)
    out = ["Success [95 % Wilson] · mean ticks to success", "", head, rule]
    out += [row(m, lambda c: (
        f"{c['successes']}/{c['episodes']} "
        f"[{100 * c['ci95'][0]:.0f}, {100 * c['ci95'][1]:.0f}] · "
        f"{_fmt(c['ticks_to_success_mean'], 1)}")) for m in modes]
    out += ["", "Largest |a_t − a_{t−1}| at chunk switches / at other ticks "
            "(m per tick, dx dy dz; mean over episodes of each one's max)",
            "", head, rule]
    out += [row(m, lambda c: f"{_fmt(c['switch_jump_mean'])} / "
                f"{_fmt(c['other_jump_mean'])}") for m in modes]
    out += ["", "Mean |a_t − a_{t−1}| at chunk switches / at other ticks "
            "(m per tick, dx dy dz; per episode, then over episodes)", "",
            head, rule]
    out += [row(m, lambda c: f"{_fmt(c['switch_step_mean'])} / "
                f"{_fmt(c['other_step_mean'])}") for m in modes]
    out += ["", "Mean jerk |a_t − 2a_{t−1} + a_{t−2}|", "", head, rule]
    out += [row(m, lambda c: _fmt(c["mean_jerk"])) for m in modes]
    return "\n".join(out)


# ---- the server --------------------------------------------------------------

@contextlib.contextmanager
def serve(binary, package, log_path):
    """gcvla_server on a loopback port the kernel picks (package "default":
    the embedded tiny weights), until the block ends -> its address, read
    from its "listening on" line once it answers."""
    argv = [binary, "--listen", "127.0.0.1:0", "--metrics_address=",
            "--intra_op_threads", "1", "--grace_period_s", "1"]
    if package != "default":
        argv += ["--model_dir", package]
    with open(log_path, "w") as log:
        process = subprocess.Popen(argv, stdout=log, stderr=log)
    try:
        deadline = time.monotonic() + 120
        address = None
        while True:
            if process.poll() is not None:
                raise RuntimeError(f"gcvla_server exited with "
                                   f"{process.returncode}; see {log_path}")
            if address is None:
                with open(log_path) as log:
                    found = re.search(r"listening on \S+ \(port (\d+)\)",
                                      log.read())
                if found:
                    address = f"127.0.0.1:{found.group(1)}"
            try:
                if address is not None:
                    with PolicyClient(address, timeout=5) as c:
                        c.model_info()
                    break
            except Exception:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"gcvla_server did not answer in 120 s; "
                                   f"see {log_path}")
            time.sleep(0.5)  # polling a starting process
        yield address
    finally:
        process.terminate()
        process.wait(timeout=30)


# ---- main --------------------------------------------------------------------

def parse_args(argv):
    p = argparse.ArgumentParser(
        prog="gcvla-rtc-eval", description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--address", default="",
                       help="a running gcvla_server host:port")
    where.add_argument("--package", default="",
                       help="a model package directory to serve (or "
                       "'default': the embedded tiny weights); needs "
                       "--server_binary")
    p.add_argument("--server_binary",
                   default=os.environ.get("GCVLA_SERVER_BINARY",
                                          "build/server/gcvla_server"))
    p.add_argument("--suites", default="tabletop,clutter")
    p.add_argument("--tasks", default="reach_red_cube,reach_yellow_cube",
                   help="task names (comma-separated); empty: every task "
                   "of the suites")
    p.add_argument("--initial_states", type=int, default=20)
    p.add_argument("--seed", type=int, default=PROTOCOL_SEED)
    p.add_argument("--execution_horizon", type=int, default=5,
                   help="s: actions of a chunk executed before the next "
                   "request starts")
    p.add_argument("--delays", default="0,1,2,3,4",
                   help="inference delays d in control steps")
    p.add_argument("--modes", default=DEFAULT_MODES)
    p.add_argument("--gcrf_mode", default="off",
                   choices=("off", "router", "forced_on"))
    p.add_argument("--max_steps", type=int, default=None)
    p.add_argument("--episodes_in_parallel", type=int, default=4)
    p.add_argument("--stream", action="store_true")
    p.add_argument("--world", choices=WORLDS, default="kinematic")
    p.add_argument("--timeout_s", type=float, default=120.0)
    p.add_argument("--out", default="", help="results JSON path")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--tables", default="", metavar="RESULTS_JSON",
                   help="only print the Markdown tables of a results file "
                   "(docs/EVAL.md holds them verbatim)")
    args = p.parse_args(argv)
    try:
        args.mode_list = [parse_mode(m) for m in args.modes.split(",") if m]
        args.delay_list = [int(d) for d in args.delays.split(",") if d]
    except ValueError as e:
        p.error(str(e))
    names = [m.name for m in args.mode_list]
    if len(set(names)) != len(names):
        p.error(f"--modes: repeated mode in {names}")
    if any(d < 0 for d in args.delay_list):
        p.error(f"--delays: {args.delay_list} must be >= 0")
    if not args.address and not args.package and not args.tables:
        p.error("give --address or --package (or --tables)")
    return args, p


def _select_tasks(args, parser):
    tasks = all_tasks([s for s in args.suites.split(",") if s])
    if args.tasks:
        wanted = args.tasks.split(",")
        missing = set(wanted) - {t.name for t in tasks}
        if missing:
            parser.error(f"--tasks: no task {sorted(missing)} in "
                         f"{args.suites}")
        tasks = [t for t in tasks if t.name in wanted]
    return tasks


def prefix_skips(info, modes, delays):
    """(mode, d) cells that cannot run on this package: rtc_prefix on a
    package not trained for it is an error; d above its trained maximum is
    skipped. -> the skip set."""
    rtc = info.config.get("rtc", {}) or {}
    skip = set()
    for mode in modes:
        if mode.rtc_mode != "prefix":
            continue
        if not rtc.get("prefix_trained"):
            raise ValueError(
                f"--modes {mode.name}: package {info.config_name!r} "
                f"({info.fingerprint}) was not trained for training-time "
                "RTC (its config.json does not set rtc.prefix_trained)")
        top = int(rtc.get("prefix_max_delay_steps", 0))
        skip |= {(mode.name, d) for d in delays if d > top}
    return skip


def _protocol(args, tasks, skip):
    """What a results file says about how it was made."""
    return {
        "world": args.world, "tasks": [t.task_id for t in tasks],
        "initial_states": args.initial_states,
        "initial_state_seed": args.seed,
        "execution_horizon": args.execution_horizon,
        "delays": args.delay_list,
        "modes": [dataclasses.asdict(m) for m in args.mode_list],
        "skipped_cells": sorted([list(c) for c in skip]),
        "gcrf_mode": args.gcrf_mode, "stream": args.stream,
        "execution": "deterministic: the world paused while the server "
                     "computes, the answer taking over d ticks later "
                     "(gcvla_client.RealTimeChunkExecutor, delay_steps=d)",
        "blend_new_weight": BLEND_NEW_WEIGHT,
        "discontinuity": "max over dx, dy, dz (m per tick, as commanded) "
                         "|a_t - a_{t-1}|; per episode the largest at "
                         "switch ticks and at other ticks; cells report "
                         "their mean and max",
        "jerk": "mean over t >= 2 of |a_t - 2 a_{t-1} + a_{t-2}|_2 over dx, "
                "dy, dz",
        "interval": "Wilson score, 95 %",
    }


def evaluate(args, parser, address):
    tasks = _select_tasks(args, parser)
    client = PolicyClient(address, timeout=args.timeout_s)
    try:
        policy = RtcPolicy(client, args.execution_horizon, args.world,
                           args.stream)
        try:
            skip = prefix_skips(policy.info, args.mode_list, args.delay_list)
        except ValueError as e:
            parser.error(str(e))
        options = {"gcrf_mode": args.gcrf_mode}
        specs = build_specs(tasks, args.initial_states, args.mode_list,
                            args.delay_list, args.seed, options, skip)
        specs = [dataclasses.replace(s, episode=dataclasses.replace(
            s.episode, max_steps=args.max_steps)) for s in specs]
        print(f"gcvla-rtc-eval: {policy.info.config_name} "
              f"{policy.info.fingerprint[:19]}...; {len(tasks)} tasks x "
              f"{args.initial_states} states x "
              f"{len(specs) // max(1, len(tasks) * args.initial_states)} "
              f"cells = {len(specs)} episodes", flush=True)
        started = datetime.datetime.now(datetime.timezone.utc)
        start = time.monotonic()
        records, errors = run_episodes(policy, specs,
                                       args.episodes_in_parallel,
                                       Progress(len(specs),
                                                enabled=not args.quiet))
        wall_s = time.monotonic() - start
        model = policy.describe()
    finally:
        client.close()
    if errors:
        for spec, e in errors:
            print(f"gcvla-rtc-eval: episode {spec.episode_id} "
                  f"({spec.ablation}) failed: {type(e).__name__}: {e}",
                  file=sys.stderr)
        return None
    cells = aggregate(records, args.mode_list, args.delay_list)
    return {
        "format": RESULTS_FORMAT, "gcvla_sim_version": __version__,
        "model": model, "package": args.package or None,
        "protocol": _protocol(args, tasks, skip),
        "timings": {"started_at": started.isoformat(timespec="seconds"),
                    "wall_s": round(wall_s, 2), "cpus": os.cpu_count()},
        "cells": cells,
        "episodes": [r.to_json() for r in records],
    }


def markdown_from_results(results):
    """format_markdown of a results file's cells."""
    return format_markdown(results["cells"], results["protocol"]["delays"])


def main(argv=None):
    args, parser = parse_args(argv)
    if args.tables:
        with open(args.tables) as f:
            print(markdown_from_results(json.load(f)))
        return 0
    if args.address:
        results = evaluate(args, parser, args.address)
    else:
        fd, log = tempfile.mkstemp(prefix="gcvla-rtc-eval-",
                                   suffix=".server.log")
        os.close(fd)
        with serve(args.server_binary, args.package, log) as address:
            results = evaluate(args, parser, address)
    if results is None:
        print("gcvla-rtc-eval: stopped; no results written", file=sys.stderr)
        return 1
    print(markdown_from_results(results))
    if args.out:
        with open(args.out, "w") as f:
            f.write(results_json(results))
        print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
