#!/usr/bin/python3
"""The openpi websocket front door's targets (issue #31), on one
gcvla_server in one run, with Python clients on both transports (the
gcvla_client PolicyClient over gRPC, gcvla_testing.openpi_ws over the
websocket: what a simulator script runs), each client a thread with its own
connection, in closed loop (the next observation when the chunk arrives):

  a_throughput  16 websocket clients vs 16 gRPC clients, 224x224 views
                (LIBERO's two), --rounds rounds of one run each, back to
                back, the order alternating: the median of the rounds'
                throughput ratios websocket / gRPC (target >= 0.9)
  b_latency     C = 1, 224x224 views: p50 websocket - p50 gRPC, blocks of
                --block requests interleaved (target <= 0.3 ms)
  c_openpi_style  16 websocket clients against this server and against
                tests/bench/openpi_style_server.py (one inference at a time
                on the same package through the PyTorch reference, as
                openpi's server does), views at the model's size (what the
                reference takes): throughput ratio (target >= 3x); and both
                at C = 1, which separates batching from the cost of one
                inference.
  d_one_at_a_time  the same 16 websocket clients against this server and
                against a second gcvla_server on the same package that runs
                one inference at a time (--max_batch_size 1 --num_workers 1):
                openpi's serving discipline on our own kernels, so the
                ratio is what batching and the worker pool buy, and nothing
                of the reference's eager PyTorch (the same >= 3x target,
                read strictly).

The server: the tiny package (gcvla-model init --seed 0), --intra_op_threads
1, its default workers and eager batching, --openpi_mapping
deploy/openpi/libero.json.

  /usr/bin/python3 tests/bench/openpi_bench.py --build build \\
      --out docs/measured/openpi_$(date -u +%F).json

Writes the JSON (per round: requests, throughput, latency percentiles, the
server's mean batch size over the round; the flags, commit, `uptime`
before and after) and prints a markdown table of the targets.
"""

import argparse
import contextlib
import datetime
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
for sub in ("client/python", "models/python", "tests/testing"):
    sys.path.insert(0, os.path.join(REPO, sub))

from gcvla_client import PolicyClient  # noqa: E402
from gcvla_testing.observations import libero_observation  # noqa: E402
from gcvla_testing.openpi_ws import WebsocketPolicyClient  # noqa: E402

START_TIMEOUT_S = 180
LISTENING = re.compile(r"gcvla_server: listening on \S+ \(port (\d+)\)")
OPENPI = re.compile(r"openpi websocket listening on \S+ \(port (\d+)\)")
METRICS = re.compile(r"metrics on http://\S+ \(port (\d+)\)")
STYLE = re.compile(r"openpi-style server listening on \S+ \(port (\d+)\)")


def uptime():
    return subprocess.run(["uptime"], capture_output=True,
                          text=True).stdout.strip()


@contextlib.contextmanager
def process(command, ready, log_dir, name, env=None):
    """A child whose log matches `ready` (a regex) -> (match, log path)."""
    log_path = os.path.join(log_dir, f"{name}.log")
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            text = open(log_path, errors="replace").read()
            match = all(r.search(text) for r in ready)
            if match:
                yield [r.search(text) for r in ready], log_path
                break
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{name} did not start:\n{text}")
            time.sleep(0.1)
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def percentile(values, q):
    """Nearest-rank percentile."""
    ordered = sorted(values)
    return ordered[max(0, int(round(q / 100 * len(ordered) + 0.5)) - 1)]


def metric(port, name):
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics",
                                timeout=30) as reply:
        text = reply.read().decode()
    return sum(float(m.group(1)) for m in re.finditer(
        rf"^{re.escape(name)}(?:{{[^}}]*}})? (\S+)$", text, re.M))


class Target:
    """Where one transport's clients go: opens a per-client stepper."""

    def __init__(self, kind, host, port, size):
        self.kind, self.host, self.port, self.size = kind, host, port, size

    def open(self, i):
        """-> (step(), close()) for client i's episode; step() returns the
        server's own time for the request in seconds (gRPC's
        ServerTiming.total_us, the websocket's server_timing.infer_ms; the
        openpi-style server's infer_ms is its policy call alone)."""
        obs, images, state = libero_observation(1000 + i, size=self.size)
        if self.kind == "websocket":
            client = WebsocketPolicyClient(self.host, self.port)
            return (lambda: client.infer(obs)["server_timing"]["infer_ms"]
                    / 1e3), client.close
        client = PolicyClient(f"{self.host}:{self.port}", timeout=120)
        episode = client.episode(f"bench-grpc-{i}",
                                 instruction=obs["prompt"])
        return (lambda: episode.act(images, state).timing.total_us / 1e6,
                client.close)


def closed_loop(target, clients, duration_s, warmup_s, metrics_port=None):
    """`clients` threads, each its own connection, stepping until the
    window closes; throughput and latencies from the answers that arrive
    inside the window [start + warmup_s, start + warmup_s + duration_s]."""
    steppers = [target.open(i) for i in range(clients)]
    latencies, errors = [[] for _ in range(clients)], []
    go = threading.Event()
    window = []
    before = {}

    def run(i):
        step = steppers[i][0]
        try:
            go.wait()
            while True:
                start = time.monotonic()
                if start >= window[1]:
                    return
                step()
                end = time.monotonic()
                if window[0] <= end <= window[1]:
                    latencies[i].append(end - start)
        except Exception as e:  # reported in the result
            errors.append(repr(e))

    threads = [threading.Thread(target=run, args=(i,)) for i in
               range(clients)]
    for t in threads:
        t.start()
    t0 = time.monotonic()
    window.extend((t0 + warmup_s, t0 + warmup_s + duration_s))
    go.set()
    if metrics_port:
        while time.monotonic() < window[0]:
            time.sleep(0.01)
        before = {n: metric(metrics_port, n) for n in
                  ("gcvla_batch_size_sum", "gcvla_batch_size_count")}
    for t in threads:
        t.join()
    result = {}
    if metrics_port:
        after = {n: metric(metrics_port, n) for n in before}
        batches = after["gcvla_batch_size_count"] - before[
            "gcvla_batch_size_count"]
        result["server_mean_batch_size"] = round(
            (after["gcvla_batch_size_sum"] - before["gcvla_batch_size_sum"])
            / batches, 2) if batches else None
    for _, close in steppers:
        close()
    every = [x for run in latencies for x in run]
    result.update({
        "transport": target.kind, "clients": clients,
        "image_size": target.size, "duration_s": duration_s,
        "requests": len(every), "errors": errors[:5],
        "throughput_rps": round(len(every) / duration_s, 2),
        "latency_ms": {q: round(percentile(every, int(q[1:])) * 1e3, 3)
                       for q in ("p50", "p90", "p99")} if every else {}})
    return result


def sequential_latencies(target, requests):
    """One client, `requests` steps after 5 unmeasured -> [(latency,
    latency - the server's own time)] in seconds."""
    step, close = target.open(0)
    try:
        for _ in range(5):
            step()
        out = []
        for _ in range(requests):
            start = time.monotonic()
            server_s = step()
            latency = time.monotonic() - start
            out.append((latency, latency - server_s))
        return out
    finally:
        close()


def scenario_a(args, ws, grpc, metrics_port):
    """Rounds of one websocket run and one gRPC run back to back, the
    order alternating; the ratio is the median of the rounds' own ratios
    (each pairs two runs a few seconds apart, so the shared machine's
    drifting load cancels better than across rounds)."""
    rounds = []
    for i in range(args.rounds):
        order = (ws, grpc) if i % 2 == 0 else (grpc, ws)
        runs = {t.kind: closed_loop(t, 16, args.duration_s, args.warmup_s,
                                    metrics_port) for t in order}
        runs["ratio"] = round(runs["websocket"]["throughput_rps"] /
                              runs["grpc"]["throughput_rps"], 3)
        rounds.append(runs)
    ratio = statistics.median(r["ratio"] for r in rounds)
    return {"rounds": rounds,
            "websocket_rps": statistics.median(
                r["websocket"]["throughput_rps"] for r in rounds),
            "grpc_rps": statistics.median(r["grpc"]["throughput_rps"]
                                          for r in rounds),
            "ratio": ratio,
            "ratio_range": [min(r["ratio"] for r in rounds),
                            max(r["ratio"] for r in rounds)],
            "target": ">= 0.9", "met": ratio >= 0.9}


def scenario_b(args, ws, grpc):
    """The target's own measure, the p50 difference of client latencies;
    and, steadier on a shared machine, the p50 difference of what each
    request spent outside the server's own time (transport, client and
    the hand-offs), where the compute's variance cancels."""
    samples = {"websocket": [], "grpc": []}
    for i in range(args.rounds * 2):
        for t in ((ws, grpc) if i % 2 == 0 else (grpc, ws)):
            samples[t.kind] += sequential_latencies(t, args.block)

    def ms(kind, q, column):
        return round(percentile([x[column] for x in samples[kind]], q)
                     * 1e3, 3)

    out = {"requests_each": len(samples["grpc"])}
    for kind in samples:
        out[f"{kind}_p50_ms"] = ms(kind, 50, 0)
        out[f"{kind}_p90_ms"] = ms(kind, 90, 0)
        out[f"{kind}_outside_server_p50_ms"] = ms(kind, 50, 1)
    delta = round(out["websocket_p50_ms"] - out["grpc_p50_ms"], 3)
    out.update({
        "delta_p50_ms": delta,
        "delta_outside_server_p50_ms": round(
            out["websocket_outside_server_p50_ms"] -
            out["grpc_outside_server_p50_ms"], 3),
        "target": "<= 0.3 ms", "met": delta <= 0.3})
    return out


def scenario_c(args, ours, theirs, metrics_port):
    runs = {}
    for clients in (1, 16):
        runs[f"ours_c{clients}"] = closed_loop(
            ours, clients, args.duration_s, args.warmup_s, metrics_port)
        runs[f"openpi_style_c{clients}"] = closed_loop(
            theirs, clients, args.duration_s, args.warmup_s)
    ratio = round(runs["ours_c16"]["throughput_rps"] /
                  runs["openpi_style_c16"]["throughput_rps"], 2)
    return {"runs": runs, "ratio_c16": ratio,
            "ratio_c1": round(runs["ours_c1"]["throughput_rps"] /
                              runs["openpi_style_c1"]["throughput_rps"], 2),
            "target": ">= 3x at 16 clients", "met": ratio >= 3.0}


def scenario_d(args, ours, one_at_a_time, metrics_port):
    runs = {}
    for i in range(args.rounds // 2):
        order = ((ours, "ours"), (one_at_a_time, "one_at_a_time"))
        for target, name in (order if i % 2 == 0 else order[::-1]):
            runs.setdefault(name, []).append(closed_loop(
                target, 16, args.duration_s, args.warmup_s,
                metrics_port if name == "ours" else None))
    ratios = [round(o["throughput_rps"] / t["throughput_rps"], 3)
              for o, t in zip(runs["ours"], runs["one_at_a_time"])]
    ratio = statistics.median(ratios)
    return {"runs": runs, "round_ratios": ratios, "ratio_c16": ratio,
            "target": ">= 3x at 16 clients", "met": ratio >= 3.0}


def table(result):
    yes = {True: "yes", False: "**no**"}
    rows = ["| target | measured | met |", "|---|---|---|"]
    if "a_throughput" in result:
        a = result["a_throughput"]
        rows.append(
            f"| a: 16 websocket / 16 gRPC clients, throughput >= 0.9x "
            f"(median of {len(a['rounds'])} paired rounds) | "
            f"{a['ratio']:.2f}x (rounds {a['ratio_range'][0]:.2f}-"
            f"{a['ratio_range'][1]:.2f}x; medians {a['websocket_rps']:.1f} / "
            f"{a['grpc_rps']:.1f} req/s) | {yes[a['met']]} |")
    if "b_latency" in result:
        b = result["b_latency"]
        rows.append(
            f"| b: C = 1, 224x224, p50 websocket - gRPC <= 0.3 ms | "
            f"{b['websocket_p50_ms']:.2f} - {b['grpc_p50_ms']:.2f} ms = "
            f"{b['delta_p50_ms']:.2f} ms (outside the server's own time: "
            f"{b['websocket_outside_server_p50_ms']:.2f} - "
            f"{b['grpc_outside_server_p50_ms']:.2f} ms = "
            f"{b['delta_outside_server_p50_ms']:.2f} ms) | {yes[b['met']]} |")
    if "c_openpi_style" in result:
        c = result["c_openpi_style"]
        rows.append(
            f"| c: 16 clients, ours / openpi-style >= 3x | "
            f"{c['runs']['ours_c16']['throughput_rps']:.1f} / "
            f"{c['runs']['openpi_style_c16']['throughput_rps']:.1f} req/s = "
            f"{c['ratio_c16']:.2f}x | {yes[c['met']]} |")
    if "d_one_at_a_time" in result:
        d = result["d_one_at_a_time"]
        rows.append(
            f"| d: 16 clients, ours / ours one at a time (--max_batch_size 1 "
            f"--num_workers 1) >= 3x (median of {len(d['round_ratios'])} "
            f"paired rounds) | {d['ratio_c16']:.2f}x (rounds "
            f"{min(d['round_ratios']):.2f}-{max(d['round_ratios']):.2f}x) | "
            f"{yes[d['met']]} |")
    return "\n".join(rows)


def git_commit():
    return subprocess.run(["git", "-C", REPO, "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--build", default=os.path.join(REPO, "build"))
    parser.add_argument("--out", required=True)
    parser.add_argument("--duration_s", type=float, default=4.0,
                        help="measured window of each closed-loop run")
    parser.add_argument("--warmup_s", type=float, default=1.0)
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--block", type=int, default=25,
                        help="C = 1 requests per interleaved block")
    parser.add_argument("--scenarios", default="a,b,c,d",
                        help="which of a,b,c,d to run")
    args = parser.parse_args()
    wanted = set(args.scenarios.split(","))
    server_bin = os.path.join(args.build, "server/gcvla_server")
    model_bin = os.path.join(args.build, "models/gcvla-model")
    flags = ["--intra_op_threads", "1", "--openpi_listen", "127.0.0.1:0",
             "--openpi_mapping", "deploy/openpi/libero.json",
             "--metrics_address=127.0.0.1:0", "--grace_period_s", "1"]
    result = {"command": " ".join(sys.argv), "commit": git_commit(),
              "started_at": datetime.datetime.now(
                  datetime.timezone.utc).isoformat(timespec="seconds"),
              "machine": {"cores": len(os.sched_getaffinity(0))},
              "server_flags": ["--model_dir", "<tiny, seed 0>"] + flags,
              "uptime_before": uptime()}
    with tempfile.TemporaryDirectory(prefix="openpi_bench_") as tmp:
        package = os.path.join(tmp, "tiny")
        subprocess.run([model_bin, "init", "--config",
                        os.path.join(REPO, "models/configs/tiny.json"),
                        "--seed", "0", "--out", package], check=True,
                       capture_output=True, timeout=300)
        env = dict(os.environ, PYTHONPATH=":".join(
            os.path.join(REPO, p) for p in ("models/python", "tests/testing")))
        with process([server_bin, "--listen", "127.0.0.1:0", "--model_dir",
                      package] + flags,
                     [LISTENING, OPENPI, METRICS,
                      re.compile("SERVING")], tmp, "gcvla_server",
                     ) as (m, _), \
                process([sys.executable, os.path.join(
                    os.path.dirname(__file__), "openpi_style_server.py"),
                    "--package", package], [STYLE], tmp, "openpi_style",
                    env=env) as (s, _), \
                process([server_bin, "--listen", "127.0.0.1:0", "--model_dir",
                         package, "--max_batch_size", "1", "--num_workers",
                         "1"] + flags,
                        [LISTENING, OPENPI, METRICS, re.compile("SERVING")],
                        tmp, "gcvla_server_one_at_a_time") as (one, _):
            grpc_port, ws_port, metrics_port = (int(x.group(1))
                                                for x in m[:3])
            style_port = int(s[0].group(1))
            ws224 = Target("websocket", "127.0.0.1", ws_port, 224)
            grpc224 = Target("grpc", "127.0.0.1", grpc_port, 224)
            if "a" in wanted:
                result["a_throughput"] = scenario_a(args, ws224, grpc224,
                                                    metrics_port)
            if "b" in wanted:
                result["b_latency"] = scenario_b(args, ws224, grpc224)
            if "c" in wanted:
                result["c_openpi_style"] = scenario_c(
                    args, Target("websocket", "127.0.0.1", ws_port, 32),
                    Target("websocket", "127.0.0.1", style_port, 32),
                    metrics_port)
            if "d" in wanted:
                result["d_one_at_a_time"] = scenario_d(
                    args, ws224, Target("websocket", "127.0.0.1",
                                        int(one[1].group(1)), 224),
                    metrics_port)
    result["uptime_after"] = uptime()
    result["table"] = table(result)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
        f.write("\n")
    print(result["table"])


if __name__ == "__main__":
    main()
