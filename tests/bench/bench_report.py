#!/usr/bin/python3
"""Writes docs/BENCHMARKS.md and the concurrency plot from run_bench.sh's
JSON results (gcvla_loadgen --json, inprocess_bench, model_bench). The
analysis text comes verbatim from tests/bench/bench_notes.md when present."""
import argparse
import json
import os
import platform


def load(path):
    with open(path) as f:
        return json.load(f)


def machine():
    model = "unknown"
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    with open("/proc/loadavg") as f:
        loadavg = " ".join(f.read().split()[:3])
    return (f"{os.cpu_count()} cores, {model}, Linux {platform.release()}; "
            f"load average at report time {loadavg} (a shared VM: absolute "
            f"numbers move with the host's load; ratios within one run are "
            f"what to read)")


def best_inprocess(inproc, max_batch):
    rows = [r for r in inproc["results"] if r["batch_size"] <= max_batch]
    return max(rows, key=lambda r: r["requests_per_s"])


def inproc_row(inproc, batch):
    for r in inproc["results"]:
        if r["batch_size"] == batch:
            return r
    return None


def ms(us):
    return f"{us / 1000:.2f}"


def inprocess_table(config, inproc):
    lines = [f"### `{config}` ({inproc['fingerprint'][:19]}…)", "",
             "| batch | mean batch ms | p50 batch ms | p99 batch ms | "
             "requests/s | µs/request |", "|---|---|---|---|---|---|"]
    for r in inproc["results"]:
        lines.append(f"| {r['batch_size']} | {r['mean_batch_ms']:.2f} | "
                     f"{r['p50_batch_ms']:.2f} | {r['p99_batch_ms']:.2f} | "
                     f"{r['requests_per_s']:.1f} | {r['us_per_request']:.0f} |")
    return lines


def sweep_table(config, label, sweep, baseline_rps):
    lines = ["| config | batching | C | throughput req/s | p50 ms | p99 ms | "
             "mean batch (req-weighted / per batch) | queue µs | preprocess µs "
             "| compute µs | errors | served / in-process |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sweep:
        s, lat = r["server"], r["latency_us"]
        if r["requests"]["ok"] == 0:
            lines.append(f"| {config} | {label} | {r['concurrency']} | — "
                         "(nothing completed in the window: one closed-loop "
                         "cycle outlasted it) | | | | | | | "
                         f"{r['requests']['failed']} | |")
            continue
        lines.append(
            f"| {config} | {label} | {r['concurrency']} | "
            f"{r['throughput_rps']:.1f} | {ms(lat['p50'])} | {ms(lat['p99'])} "
            f"| {s['mean_batch_size']:.2f} / {s['mean_batch_size_per_batch']:.2f} "
            f"| {s['mean_queue_us']:.0f} | {s['mean_preprocess_us']:.0f} | "
            f"{s['mean_compute_us']:.0f} | {r['requests']['failed']} | "
            f"{r['throughput_rps'] / baseline_rps:.2f} |")
    return lines


def at_c(sweep, c):
    for r in sweep:
        if r["concurrency"] == c:
            return r
    return None


def verdict(ok):
    return "**held**" if ok else "**missed**"


def targets(args, res):
    tiny = res.get("tiny")
    if tiny is None:
        return ["(tiny was not run)"]
    lines = []
    inproc1 = inproc_row(tiny["inproc"], 1)
    for label, sweep in (("batching on", tiny["batched"]),
                         ("max_batch_size=1", tiny["unbatched"])):
        c1 = at_c(sweep, 1)
        if c1 and inproc1:
            over = c1["latency_us"]["p50"] / 1000 - inproc1["p50_batch_ms"]
            same_run = (c1["latency_us"]["mean"] -
                        c1["server"]["mean_compute_us"]) / 1000
            judged = (verdict(over <= 0.5) if over >= 0 else
                      "**not measurable this way** (negative: the machine's "
                      "load changed between the two runs)")
            lines.append(
                f"- Server overhead at C=1 ({label}): p50 served "
                f"{ms(c1['latency_us']['p50'])} ms − p50 in-process Act(batch 1) "
                f"{inproc1['p50_batch_ms']:.2f} ms = **{over:.2f} ms** "
                f"(target ≤ 0.5 ms): {judged}. Within the same run, mean "
                f"client latency − mean server compute_us = **{same_run:.2f} "
                f"ms** (queue {c1['server']['mean_queue_us']:.0f} µs, "
                f"preprocess {c1['server']['mean_preprocess_us']:.0f} µs, the "
                f"rest RPC and hand-offs): {verdict(same_run <= 0.5)}")
    best = best_inprocess(tiny["inproc"], args.max_batch)
    peak = max(tiny["batched"], key=lambda r: r["throughput_rps"])
    ratio = peak["throughput_rps"] / best["requests_per_s"]
    lines.append(
        f"- Saturation: best served {peak['throughput_rps']:.1f} req/s (C="
        f"{peak['concurrency']}) vs best in-process {best['requests_per_s']:.1f}"
        f" req/s (batch {best['batch_size']} ≤ {args.max_batch}) = "
        f"**{ratio:.2f}×** (target ≥ 0.9×): {verdict(ratio >= 0.9)}")
    on, off = at_c(tiny["batched"], 16), at_c(tiny["unbatched"], 16)
    if on and off:
        gain = on["throughput_rps"] / off["throughput_rps"]
        spread = on["latency_us"]["p99"] / max(1, on["latency_us"]["p50"])
        lines.append(
            f"- Batching at C=16: {on['throughput_rps']:.1f} vs "
            f"{off['throughput_rps']:.1f} req/s = **{gain:.2f}×** (target ≥ "
            f"1.5×): {verdict(gain >= 1.5)}; p99/p50 = {spread:.2f} (target ≤ "
            f"2): {verdict(spread <= 2)}")
    return lines


def model_bench_table(path):
    if not os.path.exists(path):
        return ["(model_bench was not run)"]
    data = load(path)
    lines = ["| benchmark | wall ms per call | wall ms per request | "
             "requests/s (wall) | iterations |", "|---|---|---|---|---|"]
    times = {}
    for b in data["benchmarks"]:
        t_ms = b["real_time"] if b["time_unit"] == "ms" else b["real_time"] / 1e3
        batch = int(b["name"].rsplit("/", 1)[1])
        times[b["name"]] = t_ms
        lines.append(f"| {b['name']} | {t_ms:.2f} | {t_ms / batch:.2f} | "
                     f"{1000 * batch / t_ms:.1f} | {b['iterations']} |")
    lines += ["", "(Per request from wall time ÷ batch; model_bench's own "
              "`us_per_request` counter divides by the main thread's CPU "
              "time, which undercounts when libtorch's intra-op threads do the "
              "work, so it is not shown.)"]
    flow, prefix = times.get("BM_FlowSteps/tiny/1"), times.get(
        "BM_PrefixEncode/tiny/1")
    if flow is not None and prefix is not None:
        lines += ["", f"Target \"10 flow steps cost less than the prefix encode "
                  f"at batch 1 (tiny)\": flow steps {flow:.3f} ms vs prefix "
                  f"encode {prefix:.3f} ms: {verdict(flow < prefix)}."]
    return lines


def plot(args, res):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, (ax_t, ax_p) = plt.subplots(1, 2, figsize=(11, 4.2))
    for config, r in res.items():
        for key, label, style in (("batched", f"batch ≤ {args.max_batch}", "-o"),
                                  ("unbatched", "max_batch_size=1", "--s")):
            points = [x for x in r[key] if x["requests"]["ok"] > 0]
            cs = [x["concurrency"] for x in points]
            ax_t.plot(cs, [x["throughput_rps"] for x in points], style,
                      label=f"{config}, {label}")
            ax_p.plot(cs, [x["latency_us"]["p99"] / 1000 for x in points],
                      style, label=f"{config}, {label}")
    for ax, title, unit in ((ax_t, "throughput", "requests/s"),
                            (ax_p, "p99 latency", "ms")):
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel("concurrent episodes C (closed loop)")
        ax.set_ylabel(unit)
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    ax_t.legend(fontsize=8)
    fig.suptitle("gcvla_server on loopback, gcvla_loadgen closed loop "
                 f"({os.cpu_count()} cores)")
    fig.tight_layout()
    fig.savefig(args.plot, dpi=110)
    return True


def main():
    p = argparse.ArgumentParser()
    for flag in ("results", "configs", "max_batch", "queue_delay_us",
                 "point_s", "warmup_s", "sweep", "elapsed_s", "markdown",
                 "plot"):
        p.add_argument("--" + flag, required=True)
    args = p.parse_args()
    args.max_batch = int(args.max_batch)
    res = {}
    for c in args.configs.split():
        d = args.results
        res[c] = {"inproc": load(f"{d}/inprocess_{c}.json"),
                  "batched": load(f"{d}/sweep_{c}_batched.json"),
                  "unbatched": load(f"{d}/sweep_{c}_unbatched.json"),
                  "act": load(f"{d}/act_{c}_c16.json"),
                  "stream": load(f"{d}/stream_{c}_c16.json")}
    lg = (f"build-load/client/loadgen/gcvla_loadgen --target 127.0.0.1:PORT "
          f"--duration_s {args.point_s} --warmup_s {args.warmup_s} --quiet "
          f"--wait_for_server_s 120 --timeout_ms 60000")
    srv = (f"build-load/server/gcvla_server --model_dir PKG --listen "
           f"127.0.0.1:PORT --metrics_address 127.0.0.1:PORT2 "
           f"--max_batch_size {args.max_batch} "
           f"--max_queue_delay_us {args.queue_delay_us} --max_queue_size 256 "
           f"--num_workers 1")
    out = ["# Benchmarks", "",
           "Generated by `tests/bench/run_bench.sh` (which calls "
           "`tests/bench/bench_report.py`); do not edit by hand — the analysis "
           "section comes from `tests/bench/bench_notes.md`.", "",
           f"**Machine:** {machine()}.", "",
           f"Benchmark time: {args.elapsed_s} s. Loadgen: 3 views per request "
           "at 224×224 JPEG (quality 90, 8 distinct frames encoded once), "
           "diagnostics SUMMARY, closed loop (each episode sends its next "
           "observation with the returned EpisodeState when its chunk "
           "arrives). Latency is client-measured, percentiles nearest-rank.",
           "", "## Targets (tiny)", ""] + targets(args, res)
    notes = os.path.join(os.path.dirname(__file__), "bench_notes.md")
    if os.path.exists(notes):
        out += ["", open(notes).read().rstrip()]
    out += ["", "## In-process baseline: `PolicyModel::Act` alone", "",
            "No RPC, no decoding or resizing: `SyntheticActInput` observations "
            "already at the model's image size. Command: "
            "`build-load/tests/bench/inprocess_bench --model_dir PKG "
            "--min_time_s 1 --min_iterations 3` (libtorch default threads, as "
            "the server).", ""]
    for c, r in res.items():
        out += inprocess_table(c, r["inproc"]) + [""]
    out += ["## Served: closed-loop concurrency sweep", "",
            f"Server: `{srv}` (and the same with `--max_batch_size 1`). "
            f"Loadgen: `{lg} --sweep {args.sweep} --json FILE`.", "",
            "served / in-process = served throughput ÷ the best in-process "
            "throughput at a batch the server may form (≤ max_batch_size; "
            "batch 1 for max_batch_size=1). Mean batch: request-weighted (what "
            "an average request ran in) / per batch (the batches themselves).",
            ""]
    for c, r in res.items():
        for key, label, mb in (("batched", f"≤ {args.max_batch}", args.max_batch),
                               ("unbatched", "1", 1)):
            base = best_inprocess(r["inproc"], mb)["requests_per_s"]
            out += sweep_table(c, label, r[key], base) + [""]
    out += ["![throughput and p99 against concurrency](bench_concurrency.png)",
            "", "## Act vs StreamActions at C=16 (batching on)", "",
            f"Loadgen: `{lg} --concurrency 16 [--stream]`.", "",
            "| config | transport | throughput req/s | p50 ms | p99 ms | mean "
            "batch | errors |", "|---|---|---|---|---|---|---|"]
    for c, r in res.items():
        for key in ("act", "stream"):
            x = r[key]
            out.append(f"| {c} | {x['transport']} | {x['throughput_rps']:.1f} | "
                       f"{ms(x['latency_us']['p50'])} | "
                       f"{ms(x['latency_us']['p99'])} | "
                       f"{x['server']['mean_batch_size']:.2f} | "
                       f"{x['requests']['failed']} |")
    out += ["", "## model_bench", "",
            "Command: `build-load/tests/bench/model_bench "
            "--benchmark_min_time=0.5` (libtorch's default intra-op threads).", ""]
    out += model_bench_table(f"{args.results}/model_bench.json")
    if not plot(args, res):
        out += ["", "(plot skipped: matplotlib is missing; "
                "`deploy/install-deps.sh` installs python3-matplotlib)"]
    with open(args.markdown, "w") as f:
        f.write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
