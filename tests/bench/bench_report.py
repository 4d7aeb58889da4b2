#!/usr/bin/python3
"""Writes docs/BENCHMARKS.md and the concurrency plot from run_bench.sh's
JSON results (gcvla_loadgen --json, inprocess_bench, model_bench). The
analysis text comes verbatim from tests/bench/bench_notes.md when present,
the scheduling section (tests/bench/scheduling_bench.py's) from
tests/bench/scheduling_notes.md and the openpi websocket section
(tests/bench/openpi_bench.py's) from tests/bench/openpi_notes.md."""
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


def mflop(flops):
    m = flops / 1e6
    return f"{m:,.0f}" if m >= 1000 else f"{m:.4g}"


def flops_line(inproc):
    """Matmul work per request and the same-run sgemm probe, or [] when the
    JSON predates them."""
    f = inproc.get("flops_per_request")
    if not f:
        return []
    line = (f"Matmul FLOPs per request (`models/model_flops.h`): "
            f"**{mflop(f['total'])} MFLOP** = prefix {mflop(f['prefix'])} + "
            f"{f['flow_steps']} flow steps × {mflop(f['flow_step'])} + GCRF "
            f"{mflop(f['gcrf'])} MFLOP.")
    probe = inproc.get("sgemm_probe_gflops")
    if probe:
        line += (f" Same-run sgemm probe (1024³ float32 `torch::mm`, best "
                 f"run): {probe:.1f} GFLOP/s.")
    return [line, ""]


def inprocess_table(config, inproc):
    has_flops = all("gflops" in r for r in inproc["results"])
    has_probe = all("fraction_of_probe" in r for r in inproc["results"])
    head = ("| batch | mean batch ms | p50 batch ms | p99 batch ms | "
            "requests/s | µs/request |")
    rule = "|---|---|---|---|---|---|"
    if has_flops:
        head += " GFLOP/s |"
        rule += "---|"
    if has_probe:
        head += " % of sgemm probe |"
        rule += "---|"
    lines = [f"### `{config}` ({inproc['fingerprint'][:19]}…)", ""]
    lines += flops_line(inproc) + [head, rule]
    for r in inproc["results"]:
        row = (f"| {r['batch_size']} | {r['mean_batch_ms']:.2f} | "
               f"{r['p50_batch_ms']:.2f} | {r['p99_batch_ms']:.2f} | "
               f"{r['requests_per_s']:.1f} | {r['us_per_request']:.0f} |")
        if has_flops:
            row += f" {r['gflops']:.1f} |"
        if has_probe:
            row += f" {100 * r['fraction_of_probe']:.1f} % |"
        lines.append(row)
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


SERVERS = (("eager", "eager ≤ {mb}"), ("fixed_delay", "fixed delay ≤ {mb}"),
           ("unbatched", "max_batch_size=1"))


def server_overhead_ms(point):
    """Mean client latency − mean server compute, in ms, within one run."""
    return (point["latency_us"]["mean"] - point["server"]["mean_compute_us"]) / 1000


def inprocess_targets(config, inproc, probe_target):
    lines = []
    one, sixteen = inproc_row(inproc, 1), inproc_row(inproc, 16)
    if one and sixteen:
        ratio = sixteen["us_per_request"] / one["us_per_request"]
        lines.append(
            f"- {config}, in-process cost per request at batch 16 ÷ batch 1: "
            f"{sixteen['us_per_request']:.0f} / {one['us_per_request']:.0f} µs "
            f"= **{ratio:.2f}** (target ≤ 0.5): {verdict(ratio <= 0.5)}")
    if sixteen and "fraction_of_probe" in sixteen:
        frac = 100 * sixteen["fraction_of_probe"]
        lines.append(
            f"- {config} at batch 16: {sixteen['gflops']:.1f} GFLOP/s = "
            f"**{frac:.1f} %** of the sgemm probe "
            f"({inproc['sgemm_probe_gflops']:.1f} GFLOP/s) (target ≥ "
            f"{probe_target} %): {verdict(frac >= probe_target)}")
    return lines


def targets(args, res, base):
    lines = []
    for config, probe_target in (("tiny", 25), ("small", 40)):
        if config in res:
            lines += inprocess_targets(config, res[config]["inproc"],
                                       probe_target)
    if base:
        rows = ", ".join(
            f"batch {r['batch_size']}: {r['us_per_request'] / 1e6:.2f} s per "
            f"request, {r['gflops']:.1f} GFLOP/s = "
            f"{100 * r['fraction_of_probe']:.1f} % of the probe"
            for r in base["results"])
        lines.append(f"- base (reported, no target): {rows}")
    tiny = res.get("tiny")
    if tiny is None:
        return lines + ["(tiny was not served)"]
    raw, jpeg = tiny["raw"]["eager"], at_c(tiny["eager"], 1)
    for label, point, budget in (("raw RGB8 at the model's size", raw, 0.5),
                                 ("three 224×224 JPEGs", jpeg, 1.0)):
        if point is None:
            continue
        over = server_overhead_ms(point)
        s = point["server"]
        lines.append(
            f"- Served C=1 (eager), {label}: mean client latency − mean server "
            f"compute = **{over:.2f} ms** (queue {s['mean_queue_us']:.0f} µs, "
            f"preprocess {s['mean_preprocess_us']:.0f} µs, the rest RPC and "
            f"hand-offs; target ≤ {budget} ms): {verdict(over <= budget)}")
    on, off = at_c(tiny["eager"], 16), at_c(tiny["unbatched"], 16)
    best = best_inprocess(tiny["inproc"], args.max_batch)
    if on and off:
        gain = on["throughput_rps"] / off["throughput_rps"]
        vs_best = on["throughput_rps"] / best["requests_per_s"]
        spread = on["latency_us"]["p99"] / max(1, on["latency_us"]["p50"])
        lines.append(
            f"- Served C=16 (eager): {on['throughput_rps']:.1f} req/s vs "
            f"{off['throughput_rps']:.1f} with max_batch_size=1 = "
            f"**{gain:.2f}×** (target ≥ 2×): {verdict(gain >= 2)}; vs best "
            f"in-process {best['requests_per_s']:.1f} req/s (batch "
            f"{best['batch_size']}) = **{vs_best:.2f}×** (target ≥ 0.9×): "
            f"{verdict(vs_best >= 0.9)}; p99/p50 = {spread:.2f}")
    fixed = at_c(tiny["fixed_delay"], 1)
    if fixed and jpeg:
        lines.append(
            f"- Eager vs fixed delay at C=1 (JPEG): p50 "
            f"{ms(jpeg['latency_us']['p50'])} vs "
            f"{ms(fixed['latency_us']['p50'])} ms, queue "
            f"{jpeg['server']['mean_queue_us']:.0f} vs "
            f"{fixed['server']['mean_queue_us']:.0f} µs")
    return lines


RTC_TARGET = 1.5  # issue 26: <= +50 % per request at batch 16


def rtc_section(results_dir, configs):
    """The real-time chunking rows (inprocess_bench --rtc_modes, written by
    run_bench.sh to inprocess_rtc_<config>.json), or [] when there are none."""
    runs = {}
    for c in configs:
        path = f"{results_dir}/inprocess_rtc_{c}.json"
        if os.path.exists(path):
            runs[c] = load(path)
    if not runs:
        return []
    first = next(iter(runs.values()))["rtc"]
    lines = ["## Real-time chunking: cost per request (in-process)", "",
             "Every row of a batch in one RTC mode at the second step of its "
             "episode (so RTC is applied), s = "
             f"{first['executed_steps']}, d = {first['delay_steps']}, β = the "
             "package default; the modes alternate over "
             f"{first['rounds']} rounds and each keeps its median. Command: "
             "`build-load/tests/bench/inprocess_bench --config CONFIG "
             "--batch_sizes= --rtc_modes off,guided,guided_hard,prefix "
             "--rtc_batch_sizes 1,16 --min_time_s 1 --min_iterations 3` (the "
             "package made from the shipped config is marked trained for "
             "prefix mode so that the mode runs; its weights are not, and the "
             "cost does not depend on them). × off: against mode off in the "
             "same run, by wall time and by the process's CPU time (steadier "
             "when other jobs share the cores).", "",
             "| config | batch | mode | µs/request | CPU µs/request | × off | "
             "× off (CPU) |", "|---|---|---|---|---|---|---|"]
    verdicts = []
    for c, run in runs.items():
        for r in run["rtc"]["results"]:
            lines.append(f"| {c} | {r['batch_size']} | {r['mode']} | "
                         f"{r['us_per_request']:.0f} | "
                         f"{r['cpu_us_per_request']:.0f} | "
                         f"{r['ratio_to_off']:.2f} | "
                         f"{r['cpu_ratio_to_off']:.2f} |")
            if r["batch_size"] == 16 and r["mode"] in ("guided",
                                                       "guided_hard"):
                ok = r["cpu_ratio_to_off"] <= RTC_TARGET
                verdicts.append(f"{c} {r['mode']} {r['cpu_ratio_to_off']:.2f}"
                                f"× ({verdict(ok)})")
    if verdicts:
        lines += ["", "Target (issue 26): a guided request at batch 16 costs "
                  f"≤ {RTC_TARGET:.1f}× one with RTC off, by CPU time: "
                  + "; ".join(verdicts) + "."]
    return lines + [""]


def model_bench_table(path):
    if not os.path.exists(path):
        return ["(model_bench was not run)"]
    data = load(path)
    has_flops = all("gflops" in b for b in data["benchmarks"])
    head = ("| benchmark | wall ms per call | wall ms per request | "
            "requests/s (wall) | iterations |")
    rule = "|---|---|---|---|---|"
    if has_flops:
        head += " GFLOP/s (wall) | % of sgemm probe |"
        rule += "---|---|"
    lines = [head, rule]
    times = {}
    for b in data["benchmarks"]:
        t_ms = b["real_time"] if b["time_unit"] == "ms" else b["real_time"] / 1e3
        batch = int(b["name"].rsplit("/", 1)[1])
        times[b["name"]] = t_ms
        row = (f"| {b['name']} | {t_ms:.2f} | {t_ms / batch:.2f} | "
               f"{1000 * batch / t_ms:.1f} | {b['iterations']} |")
        if has_flops:
            row += (f" {b['gflops']:.1f} | "
                    f"{100 * b['fraction_of_probe']:.1f} % |")
        lines.append(row)
    lines += ["", "(Per request from wall time ÷ batch; model_bench's own "
              "`us_per_request` counter divides by the main thread's CPU "
              "time, which undercounts when libtorch's intra-op threads do the "
              "work, so it is not shown. GFLOP/s is model_bench's own wall-clock "
              "counter against its sgemm probe, measured once per run.)"]
    flow, prefix = times.get("BM_FlowSteps/tiny/1"), times.get(
        "BM_PrefixEncode/tiny/1")
    if flow is not None and prefix is not None:
        lines += ["", f"Target \"10 flow steps cost less than the prefix encode "
                  f"at batch 1 (tiny)\": flow steps {flow:.3f} ms vs prefix "
                  f"encode {prefix:.3f} ms: {verdict(flow < prefix)}."]
    return lines


PRECISION_CONFIGS = ("tiny", "small", "base")


def _precision_rows(inproc):
    """(batch -> {precision: row}) of an inprocess_bench --precisions run."""
    rows = {}
    for r in inproc["results"]:
        rows.setdefault(r["batch_size"], {})[r["precision"]] = r
    return rows


def _served_rps(served, precision):
    """The best C = 16 throughput of a precision over the alternated
    rounds of precision_bench.sh."""
    best = 0.0
    for r in served["rounds"]:
        result = r["result"]
        point = result[0] if isinstance(result, list) else result
        if r["precision"] == precision:
            best = max(best, point["throughput_rps"])
    return best


def _rss_kib(path):
    with open(path) as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return None


def precision_targets(inprocs, served, rss):
    """Issue #29's targets, each from one run's ratios."""
    lines = []
    base = inprocs.get("base")
    if base:
        rows = _precision_rows(base)
        for b in (1, 4):
            if b in rows and {"fp32", "bf16"} <= set(rows[b]):
                ratio = (rows[b]["bf16"]["cpu_us_per_request"] /
                         rows[b]["fp32"]["cpu_us_per_request"])
                lines.append(
                    f"- base, in-process, batch {b}: bf16 costs **{ratio:.2f}×** "
                    f"fp32 per request (CPU time; target ≤ 0.5×): "
                    f"{verdict(ratio <= 0.5)}.")
    for c, target in (("small", 2.0), ("tiny", 1.5)):
        if c in served:
            ratio = (_served_rps(served[c], "bf16") /
                     _served_rps(served[c], "fp32"))
            lines.append(
                f"- {c}, served C = 16: bf16 **{ratio:.2f}×** fp32 throughput "
                f"(target ≥ {target}×): {verdict(ratio >= target)}.")
    for c, target in (("small", 0.40), ("base", 0.60)):
        inproc = inprocs.get(c)
        row = _precision_rows(inproc).get(16, {}).get("bf16") if inproc else None
        if row:
            wall = row["fraction_of_probe"]
            cpu = _cpu_gflops(inproc, row) / inproc["bf16_probe_gflops"]
            lines.append(
                f"- {c} at batch 16 in bf16: **{100 * cpu:.1f} %** of the "
                f"same-run bf16 probe ({inproc['bf16_probe_gflops']:.1f} "
                f"GFLOP/s) per CPU second, {100 * wall:.1f} % per wall "
                f"second (target ≥ {100 * target:.0f} %): "
                f"{verdict(cpu >= target)}.")
    if rss.get("fp32") and rss.get("bf16"):
        ratio = rss["bf16"] / rss["fp32"]
        lines.append(
            f"- base resident memory: bf16 {rss['bf16']} KiB against fp32 "
            f"{rss['fp32']} KiB = **{ratio:.2f}×** (target ≤ 0.6×): "
            f"{verdict(ratio <= 0.6)}.")
    return lines


def _cpu_gflops(inproc, row):
    """Matmul GFLOP per CPU second of a row (its wall-time `gflops` counts
    the time slices other jobs took)."""
    return (inproc["flops_per_request"]["total"] /
            row["cpu_us_per_request"] * 1e-3)


def precision_table(config, inproc):
    lines = [f"| {config} batch | precision | µs/request (wall) | "
             "CPU µs/request | bf16 ÷ fp32 (CPU) | GFLOP/s (wall) | GFLOP "
             "per CPU-s | % of the probe of its precision (CPU) | % of its "
             "ISA peak (CPU) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for b, by in sorted(_precision_rows(inproc).items()):
        for p in ("fp32", "bf16"):
            r = by.get(p)
            if r is None:
                continue
            ratio = ""
            if p == "bf16" and "fp32" in by:
                cost = (r["cpu_us_per_request"] /
                        by["fp32"]["cpu_us_per_request"])
                ratio = f"{cost:.2f}"
            cpu = _cpu_gflops(inproc, r)
            probe = inproc["bf16_probe_gflops" if p == "bf16" else
                           "sgemm_probe_gflops"]
            peak = inproc["isa_peak"][f"{p}_peak_gflops"]
            lines.append(
                f"| {b} | {p} | {r['us_per_request']:.0f} | "
                f"{r['cpu_us_per_request']:.0f} | {ratio} | "
                f"{r['gflops']:.1f} | {cpu:.1f} | {100 * cpu / probe:.1f} % | "
                f"{100 * cpu / peak:.1f} % |")
    return lines


def precision_section(measured):
    """docs/BENCHMARKS.md's precision section from tests/bench/
    precision_bench.sh's files in `measured` (docs/measured), or []."""
    inprocs, served, rss = {}, {}, {}
    for c in PRECISION_CONFIGS:
        path = f"{measured}/precision_inprocess_{c}.json"
        if os.path.exists(path):
            inprocs[c] = load(path)
        path = f"{measured}/precision_served_{c}.json"
        if os.path.exists(path):
            served[c] = load(path)
    for p in ("fp32", "bf16"):
        path = f"{measured}/precision_rss_base_{p}.txt"
        if os.path.exists(path):
            rss[p] = _rss_kib(path)
    if not inprocs:
        return []
    first = next(iter(inprocs.values()))
    peak = first["isa_peak"]
    out = ["## Precision: fp32 against bf16 (issue #29)", "",
           "`tests/bench/precision_bench.sh` (files in `docs/measured/"
           "precision_*`): `inprocess_bench --precisions fp32,bf16 "
           "--batch_sizes 1,4,16` measures each batch size in each precision "
           "in turn in one process, between fp32 and bf16 1024³ probes; "
           "served: `gcvla_loadgen --concurrency 16` against a `--precision "
           "fp32` and a `--precision bf16` server, alternated twice, the best "
           "of each; memory: `server_rss.sh --model_dir base --precision P`. "
           "The ratios use CPU time (steadier than wall time on this shared "
           "machine: "
           f"load average {first['run']['load_average']} when the tiny run "
           "started).", "",
           f"Ceilings, one core: fp32 probe "
           f"**{first['sgemm_probe_gflops']:.1f} GFLOP/s** (OpenBLAS), bf16 "
           f"probe **{first['bf16_probe_gflops']:.1f} GFLOP/s** (oneDNN); "
           f"ISA peak = measured clock {peak['clock_ghz']:.2f} GHz × FLOP per "
           f"cycle of the widest FMA ({peak['widest_fp32_fma']}: "
           f"{peak['fp32_flop_per_cycle']} fp32, AVX512_BF16 VDPBF16PS: "
           f"{peak['bf16_flop_per_cycle']} bf16, {peak['fma_pipes']} FMA "
           f"pipes assumed) = **{peak['fp32_peak_gflops']:.0f}** fp32 and "
           f"**{peak['bf16_peak_gflops']:.0f} GFLOP/s** bf16 "
           "(`tests/bench/isa_peak.h`: features from cpuid, the clock from a "
           "dependent imul chain, since the VM's /proc/cpuinfo gives the "
           "nominal 2.1 GHz).", "",
           "The probes are wall-time best runs and the rows' CPU-time "
           "GFLOP rates are not: on a loaded machine the probes lose more "
           "than the rows (a fraction of a probe above 100 % is that), so "
           "the efficiency columns and the two efficiency targets are "
           "only as good as the machine was quiet; the bf16 ÷ fp32 cost "
           "ratios, both measured the same way in one process, are what a "
           "run measures well. Resident memory is the server's after "
           "warm-up (batches of its max_batch_size): it holds the "
           "activation heap the warm-up grew, not only the weights.", ""]
    targets = precision_targets(inprocs, served, rss)
    if targets:
        out += ["Targets:", ""] + targets + [""]
    for c, inproc in inprocs.items():
        out += precision_table(c, inproc) + [""]
    if served:
        out += ["| config | served C = 16, fp32 req/s | bf16 req/s | bf16 ÷ "
                "fp32 |", "|---|---|---|---|"]
        for c, s in served.items():
            f, b = _served_rps(s, "fp32"), _served_rps(s, "bf16")
            out.append(f"| {c} | {f:.1f} | {b:.1f} | {b / f:.2f} |")
        out.append("")
    return out


def _fp32_kernel_bins(shapes):
    """fp32_matmul_bench's shapes by product size (M K N multiply-adds):
    count and min / median / max of oneDNN ÷ OpenBLAS speed."""
    bins = [(0, 2 ** 15, "≤ 2^15"), (2 ** 15, 2 ** 20, "2^15 – 2^20"),
            (2 ** 20, 2 ** 24, "2^20 – 2^24"), (2 ** 24, 2 ** 60, "> 2^24")]
    rows = []
    for lo, hi, label in bins:
        r = sorted(s["onednn_over_openblas"] for s in shapes
                   if lo < s["m"] * s["k"] * s["n"] <= hi)
        if r:
            rows.append(f"| {label} | {len(r)} | {r[0]:.2f} | "
                        f"{r[len(r) // 2]:.2f} | {r[-1]:.2f} |")
    return rows


def _fp32_e2e_rows(config, inproc):
    """One row per batch size: best CPU µs/request of each kernel choice
    (inprocess_bench --fp32_matmuls, measured in turn) and their ratio."""
    best = {}
    for r in inproc["results"]:
        key = (r["batch_size"], r.get("fp32_matmul", "auto"))
        best[key] = min(best.get(key, 1e30), r["cpu_us_per_request"])
    rows = []
    for b in sorted({k[0] for k in best}):
        blas, auto = best.get((b, "openblas")), best.get((b, "auto"))
        if blas and auto:
            rows.append(f"| {config} | {b} | {blas:.0f} | {auto:.0f} | "
                        f"{auto / blas:.2f} |")
    return rows


def fp32_matmul_section(measured):
    """docs/BENCHMARKS.md's "fp32 matmul kernels" section from
    tests/bench/fp32_matmul_bench.sh's files in `measured`, or []."""
    path = f"{measured}/fp32_matmul_kernels.json"
    if not os.path.exists(path):
        return []
    k = load(path)
    shapes = k["shapes"]
    issue = sorted((s for s in shapes
                    if any(w.startswith("issue") for w in s["first_seen_in"])),
                   key=lambda s: s["m"] * s["k"] * s["n"])
    fused = sorted(s["onednn_fused_bias_gflops"] / s["onednn_bias_after_gflops"]
                   for s in shapes if s["bias"])
    created = sorted(s["primitive_creation_us"] for s in shapes)
    t = k["threading"]
    out = ["## fp32 matmul kernels: OpenBLAS against oneDNN (issue #29)", "",
           "`tests/bench/fp32_matmul_bench.sh` (files in `docs/measured/"
           "fp32_matmul_*`): `fp32_matmul_bench` times, per shape class, "
           "`at::linear` (OpenBLAS, its Haswell kernel here) against "
           "`OneDnnMatmul` (`models/nn/onednn_matmul.h`: oneDNN "
           f"{k['onednn_version']}'s matmul primitive on plain row-major "
           "memory, x `ab`, the weight as torch stores it described as K × N "
           "`ba`, no reorder, the primitive cached), interleaved round by "
           f"round, the best CPU time of {k['rounds']} rounds, "
           f"{k['intra_op_threads']} thread. The shapes: the issue's GEMM "
           "table and every Linear that tiny, small and base run at batch 1 "
           f"and 16, recorded from the cache while the model acts: "
           f"{len(shapes)} classes. oneDNN picked `"
           f"{'`, `'.join(sorted({s['onednn_implementation'] for s in shapes}))}"
           "` for every one.", "",
           "| M K N (multiply-adds) | shapes | oneDNN ÷ OpenBLAS, min | "
           "median | max |", "|---|---|---|---|---|"] + _fp32_kernel_bins(
               shapes) + ["",
           "| M × K × N | what | OpenBLAS GFLOP/s | oneDNN GFLOP/s | "
           "oneDNN ÷ OpenBLAS |", "|---|---|---|---|---|"]
    for s in issue:
        what = [w for w in s["first_seen_in"] if w.startswith("issue")][0]
        out.append(f"| {s['m']}×{s['k']}×{s['n']} | {what[7:]} | "
                   f"{s['openblas_gflops']:.1f} | "
                   f"{s['onednn_fused_bias_gflops']:.1f} | "
                   f"{s['onednn_over_openblas']:.2f} |")
    small = [s for s in shapes if s["m"] * s["k"] * s["n"] <= 2 ** 15]
    lost = sorted(s["onednn_over_openblas"] for s in small
                  if s["onednn_over_openblas"] < 1)
    won = [s for s in small if s["onednn_over_openblas"] >= 1]
    least = min(shapes, key=lambda s: s["m"] * s["k"] * s["n"])
    out += ["",
            f"Up to 2^15 multiply-adds the call's own cost decides (the "
            f"smallest, {least['m']}×{least['k']}×{least['n']}: OpenBLAS "
            f"{least['openblas_us']:.1f} µs, oneDNN {least['onednn_us']:.1f} "
            f"µs, the primitive cached): {len(lost)} "
            f"of {len(small)} shapes ran slower on oneDNN "
            f"({lost[0]:.2f}–{lost[-1]:.2f}×); the {len(won)} that won "
            + ("are all M = 1 products" if all(s["m"] == 1 for s in won)
               else "include M > 1 products") +
            ", a few µs each. Above 2^15 "
            "no shape lost, and from 2^20 on oneDNN's AVX-512 brgemm kernel "
            "ran about 2× OpenBLAS. So `--fp32_matmul auto` "
            "(the default) sends fp32 Linears above 2^15 multiply-adds to "
            "oneDNN where oneDNN runs AVX-512, the rest to OpenBLAS "
            "(docs/MODELS.md \"fp32 matmul kernel\"). Bias fused into the "
            f"primitive against added after: median {fused[len(fused) // 2]:.2f}× "
            "the speed (so it is fused). Primitive creation, once per shape "
            f"(the first call, less a steady one): median {created[len(created) // 2]:.0f} µs; "
            "the process's first one also initializes oneDNN. Threads: "
            f"Debian's libdnnl runs {k['onednn_cpu_runtime']} (libgomp, the "
            "runtime libtorch's intra-op pool is), and oneDNN threads as its "
            "calling thread's OpenMP setting says: on a fresh thread, as the "
            "server's workers are, that was "
            f"{t['fresh_thread_omp_max_threads_before']} (OpenMP's default, "
            "one per core) until `OneDnnMatmul` applied libtorch's intra-op "
            f"count (`at::internal::lazy_init_num_threads`): "
            f"{t['fresh_thread_omp_max_threads_after']} after, as "
            "`--intra_op_threads 1` asks.", ""]
    e2e = []
    for c in ("tiny", "small"):
        path = f"{measured}/fp32_matmul_inprocess_{c}.json"
        if os.path.exists(path):
            e2e += _fp32_e2e_rows(c, load(path))
    if e2e:
        run = load(f"{measured}/fp32_matmul_inprocess_tiny.json")["run"]
        out += [f"Run {run['date'][:10]} beside other sessions' jobs (load "
                f"average {run['load_average']} when the tiny end-to-end run "
                "started). End to end (`inprocess_bench --fp32_matmuls "
                "openblas,auto,openblas,auto --batch_sizes 1,16`: each batch "
                "size under each choice in turn, twice, in one process; the "
                "best CPU µs per request of each):", "",
                "| config | batch | openblas CPU µs/request | auto (oneDNN) | "
                "auto ÷ openblas |", "|---|---|---|---|---|"] + e2e + [""]
    return out


def _overhead_row(label, client, load, x):
    """One client's row of the served-overhead table (served_overhead_bench
    JSON, or gcvla_loadgen's with `x["latency_us"]`)."""
    if "latency_us" in x:  # gcvla_loadgen
        srv = x["server"]
        lat, compute = x["latency_us"]["mean"], srv["mean_compute_us"]
        rest = srv["mean_total_us"] - compute - srv["mean_queue_us"] - \
            srv["mean_preprocess_us"]
        return (f"| {label} | {client} | {load} | {compute:.0f} | "
                f"{lat - compute:.0f} | – | {srv['mean_queue_us']:.0f} / – | "
                f"{srv['mean_preprocess_us']:.0f} | {rest:.0f} | "
                f"{lat - srv['mean_total_us']:.0f} / – | – |")
    srv = x["server"]
    floors = (f"{x['median_floor_same_request_not_found_us']:.0f} / "
              f"{x['median_floor_empty_request_us']:.0f}"
              if x["floors"] else "–")
    return (f"| {label} | {client} | {load} | {x['mean_compute_us']:.0f} | "
            f"{x['latency_minus_compute_us']:.0f} | "
            f"{x['median_latency_minus_compute_us']:.0f} | "
            f"{srv['mean_queue_us']:.0f} / {x['median_queue_us']:.0f} | "
            f"{srv['mean_preprocess_us']:.0f} | "
            f"{srv['rest_of_total_us']:.0f} | "
            f"{x['outside_server_total_us']:.0f} / "
            f"{x['median_outside_server_total_us']:.0f} | {floors} |")


def served_overhead_section(measured):
    """docs/BENCHMARKS.md's served C = 1 overhead section from
    tests/bench/served_overhead.sh's file in `measured`, or []."""
    path = f"{measured}/served_overhead_tiny_c1.json"
    if not os.path.exists(path):
        return []
    d = load(path)
    rounds = d["rounds"]
    first = rounds[0]["bench"]
    codec = first["protobuf_us"]
    out = ["## Served C = 1 overhead: where the time goes (issue #29)", "",
           f"`{d['command']}` ({d['started_at'][:10]}): {d['server']}; raw "
           f"RGB8 views at {first['image_size']}² (3 views, "
           f"{first['mean_request_bytes']:.0f} request bytes, "
           f"{first['mean_response_bytes']:.0f} response bytes with SUMMARY "
           "diagnostics), one closed-loop episode, "
           f"{first['requests']} measured requests per run, three clients "
           "in turn per round: `served_overhead_bench` (a raw gRPC stub; "
           "after each Act two calls the server answers at the door: the "
           "same request naming a model it does not serve, NOT_FOUND before "
           "any decode, and an empty request), the same with the Acts back "
           "to back (`--floors=false`), and `gcvla_loadgen --concurrency 1 "
           "--image_encoding rgb8 --image_size 32` (what the issue-#11 "
           "target reads).", "",
           "Columns: latency is the client's; compute, queue, preprocess "
           "and total are `ServerTiming`'s; rest of total = total − queue − "
           "preprocess − compute (batch assembly and split, the output "
           "check, metrics, `EncodeActResponse` with its EpisodeState); "
           "outside = client latency − total (the unary call: the client's "
           "and server's gRPC paths, the loopback, and the hand-off of the "
           "finished response from the model worker to gRPC). Means and "
           "per-request medians, µs.", "",
           "| round | client | load average | compute | latency − compute "
           "(mean) | latency − compute (median) | queue (mean / median) | "
           "preprocess | rest of total | outside (mean / median) | door "
           "floors (median: same request refused / empty) |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rounds, 1):
        out.append(_overhead_row(i, "bench", r["bench_load_average"],
                                 r["bench"]))
        out.append(_overhead_row(i, "bench, back to back",
                                 r["bench_act_alone_load_average"],
                                 r["bench_act_alone"]))
        out.append(_overhead_row(i, "loadgen", r["loadgen_load_average"],
                                 r["loadgen"]))
    out += ["", "Client-side protobuf (best of 5, first round): request "
            f"serialize {codec['request_serialize']:.2f} µs, parse "
            f"{codec['request_parse']:.2f} µs; response serialize "
            f"{codec['response_serialize']:.2f} µs, parse "
            f"{codec['response_parse']:.2f} µs.", ""]
    return out


def pyplot():
    """matplotlib's pyplot on the Agg backend, or None when it is missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def plot(args, res):
    plt = pyplot()
    if plt is None:
        return False
    fig, (ax_t, ax_p) = plt.subplots(1, 2, figsize=(11, 4.2))
    for config, r in res.items():
        for (key, label), style in zip(SERVERS, ("-o", ":^", "--s")):
            label = label.format(mb=args.max_batch)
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


def cost_plot(path, inprocs):
    """Per-request cost against batch size, relative to batch 1."""
    plt = pyplot()
    if plt is None:
        return False
    fig, (ax_c, ax_f) = plt.subplots(1, 2, figsize=(11, 4.2))
    for config, inproc in inprocs.items():
        one = inproc_row(inproc, 1)
        if one is None:
            continue
        rows = inproc["results"]
        bs = [r["batch_size"] for r in rows]
        ax_c.plot(bs, [r["us_per_request"] / one["us_per_request"] for r in rows],
                  "-o", label=f"{config} (batch 1: {one['us_per_request'] / 1000:.1f} ms)")
        if all("fraction_of_probe" in r for r in rows):
            ax_f.plot(bs, [100 * r["fraction_of_probe"] for r in rows], "-o",
                      label=config)
    ax_c.axhline(0.5, color="grey", ls=":", label="target 0.5")
    ax_c.set_ylabel("cost per request ÷ batch 1")
    ax_c.set_title("in-process cost per request")
    ax_f.set_ylabel("% of the same-run sgemm probe")
    ax_f.set_title("matmul FLOP efficiency")
    for ax in (ax_c, ax_f):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("batch size")
        ax.set_ylim(bottom=0)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"PolicyModel::Act alone ({os.cpu_count()} cores, one "
                 "libtorch and one OpenBLAS thread)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return True


def main():
    p = argparse.ArgumentParser()
    for flag in ("results", "configs", "max_batch", "queue_delay_us",
                 "point_s", "warmup_s", "sweep", "elapsed_s", "markdown",
                 "plot", "cost_plot"):
        p.add_argument("--" + flag, required=True)
    args = p.parse_args()
    args.max_batch = int(args.max_batch)
    res = {}
    for c in args.configs.split():
        d = args.results
        res[c] = {"inproc": load(f"{d}/inprocess_{c}.json"),
                  "act": load(f"{d}/act_{c}_c16.json"),
                  "stream": load(f"{d}/stream_{c}_c16.json"),
                  "raw": {}}
        for key, _ in SERVERS:
            res[c][key] = load(f"{d}/sweep_{c}_{key}.json")
            res[c]["raw"][key] = load(f"{d}/raw_{c}_{key}.json")
    base_path = f"{args.results}/inprocess_base.json"
    base = load(base_path) if os.path.exists(base_path) else None
    lg = (f"build-load/client/loadgen/gcvla_loadgen --target 127.0.0.1:PORT "
          f"--duration_s {args.point_s} --warmup_s {args.warmup_s} --quiet "
          f"--wait_for_server_s 120 --timeout_ms 60000")
    srv = (f"build-load/server/gcvla_server --model_dir PKG --listen "
           f"127.0.0.1:PORT --metrics_address 127.0.0.1:PORT2 "
           f"--max_batch_size {args.max_batch} --batching eager|fixed_delay "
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
           "", "## Targets (issue #11)", ""] + targets(args, res, base)
    notes = os.path.join(os.path.dirname(__file__), "bench_notes.md")
    if os.path.exists(notes):
        out += ["", open(notes).read().rstrip()]
    out += ["", "## In-process baseline: `PolicyModel::Act` alone", "",
            "No RPC, no decoding or resizing: `SyntheticActInput` observations "
            "already at the model's image size. Command: "
            "`build-load/tests/bench/inprocess_bench --model_dir PKG "
            "--min_time_s 1 --min_iterations 3` (one libtorch and one OpenBLAS "
            "thread, as the server; base: `--batch_sizes 1,4 --min_iterations 1`"
            ").", ""]
    inprocs = {c: r["inproc"] for c, r in res.items()}
    if base:
        inprocs["base"] = base
    for c, inproc in inprocs.items():
        out += inprocess_table(c, inproc) + [""]
    if cost_plot(args.cost_plot, inprocs):
        out += ["![cost per request and FLOP efficiency against batch size]"
                "(bench_batch_cost.png)", ""]
    out += rtc_section(args.results, args.configs.split())
    out += precision_section(os.path.join(os.path.dirname(__file__), "..",
                                          "..", "docs", "measured"))
    out += fp32_matmul_section(os.path.join(os.path.dirname(__file__), "..",
                                            "..", "docs", "measured"))
    out += served_overhead_section(os.path.join(
        os.path.dirname(__file__), "..", "..", "docs", "measured"))
    out += ["## Served: closed-loop concurrency sweep", "",
            f"Server: `{srv}` (and `--max_batch_size 1`). "
            f"Loadgen: `{lg} --sweep {args.sweep} --json FILE`.", "",
            "served / in-process = served throughput ÷ the best in-process "
            "throughput at a batch the server may form (≤ max_batch_size; "
            "batch 1 for max_batch_size=1). Mean batch: request-weighted (what "
            "an average request ran in) / per batch (the batches themselves).",
            ""]
    for c, r in res.items():
        for key, label in SERVERS:
            mb = 1 if key == "unbatched" else args.max_batch
            baseline = best_inprocess(r["inproc"], mb)["requests_per_s"]
            out += sweep_table(c, label.format(mb=args.max_batch), r[key],
                               baseline) + [""]
    out += ["C=1 with raw RGB8 views at the model's image size "
            "(`--image_encoding rgb8 --image_size S`): no decode, no resize.",
            "", "| config | server | p50 ms | mean ms | mean compute µs | "
            "queue µs | preprocess µs | latency − compute ms |",
            "|---|---|---|---|---|---|---|---|"]
    for c, r in res.items():
        for key, label in SERVERS:
            x = r["raw"][key]
            out.append(f"| {c} | {label.format(mb=args.max_batch)} | "
                       f"{ms(x['latency_us']['p50'])} | "
                       f"{ms(x['latency_us']['mean'])} | "
                       f"{x['server']['mean_compute_us']:.0f} | "
                       f"{x['server']['mean_queue_us']:.0f} | "
                       f"{x['server']['mean_preprocess_us']:.0f} | "
                       f"{server_overhead_ms(x):.2f} |")
    out.append("")
    out += ["![throughput and p99 against concurrency](bench_concurrency.png)",
            "", "## Act vs StreamActions at C=16 (eager batching)", "",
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
            "--benchmark_min_time=0.5` (the server's threads: one libtorch, "
            "one OpenBLAS).", ""]
    out += model_bench_table(f"{args.results}/model_bench.json")
    if not plot(args, res):
        out += ["", "(plot skipped: matplotlib is missing; "
                "`deploy/install-deps.sh` installs python3-matplotlib)"]
    # Measured apart by tests/bench/scheduling_bench.py and
    # tests/bench/openpi_bench.py; kept verbatim.
    for name in ("scheduling_notes.md", "openpi_notes.md"):
        notes = os.path.join(os.path.dirname(__file__), name)
        if os.path.exists(notes):
            out += ["", open(notes).read().rstrip()]
    with open(args.markdown, "w") as f:
        f.write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
