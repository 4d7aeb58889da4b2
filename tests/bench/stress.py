#!/usr/bin/python3
"""Overload and soak runs against a real gcvla_server (docs/RELIABILITY.md).

  overload  capacity (closed loop, C = 2 x max_batch_size), then an open loop
            at 3 x capacity for 20 s, then closed loop again: how fast and how
            (RESOURCE_EXHAUSTED, p99 refusal latency) the excess is refused,
            what the accepted requests see, the server's RSS throughout, and
            how long after the load drops full throughput is back.
  soak      capacity, then an open loop at 80 % of it for --soak_s (600):
            errors, RSS growth, latency percentiles per minute.

Every number comes from this run on this machine: gcvla_loadgen's JSON and
its once-a-second progress lines, and the server's VmRSS from /proc sampled
every 100 ms. Writes <out>/<mode>.json and prints a markdown summary.

  tests/bench/stress.py overload --build build --out docs/reliability
  tests/bench/stress.py soak --build build --out docs/reliability
"""
import argparse
import datetime
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

PROGRESS = re.compile(
    r"loadgen: +([\d.]+)s( \(warm-up\))? C=\d+ ok (\d+) err (\d+) \| last 1 s: "
    r"(\d+) ok, p50 ([\d.]+) ms p99 ([\d.]+) ms")


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return 0.0


class RssSampler(threading.Thread):
    """VmRSS of `pid` every 100 ms, as (seconds since start, MiB)."""

    def __init__(self, pid):
        super().__init__(daemon=True)
        self.pid = pid
        self.start_time = time.monotonic()
        self.samples = []
        self.stopped = threading.Event()

    def run(self):
        while not self.stopped.wait(0.1):
            try:
                self.samples.append(
                    (time.monotonic() - self.start_time, rss_mib(self.pid)))
            except OSError:
                return

    def now(self):
        return time.monotonic() - self.start_time

    def between(self, t0, t1):
        return [mib for t, mib in self.samples if t0 <= t <= t1]


class AnsweredSampler(threading.Thread):
    """The server's answered-OK count (gcvla_requests_total, Act, OK) from
    /metrics every 250 ms, as (seconds since start, count)."""

    SERIES = 'gcvla_requests_total{rpc="Act",code="OK"} '

    def __init__(self, metrics_port, start_time):
        super().__init__(daemon=True)
        self.url = f"http://127.0.0.1:{metrics_port}/metrics"
        self.start_time = start_time
        self.samples = []
        self.stopped = threading.Event()

    def run(self):
        while not self.stopped.wait(0.25):
            try:
                text = urllib.request.urlopen(self.url, timeout=2).read()
            except OSError:
                continue
            for line in text.decode().splitlines():
                if line.startswith(self.SERIES):
                    self.samples.append((time.monotonic() - self.start_time,
                                         float(line.split()[-1])))

    def rate(self, t0, t1):
        """Answers per second between the samples nearest t0 and t1."""
        inside = [(t, n) for t, n in self.samples if t0 <= t <= t1]
        if len(inside) < 2 or inside[-1][0] == inside[0][0]:
            return None
        return (inside[-1][1] - inside[0][1]) / (inside[-1][0] - inside[0][0])


class Server:
    def __init__(self, args):
        self.port = free_port()
        self.metrics_port = free_port()
        self.log = tempfile.NamedTemporaryFile(
            prefix="gcvla_stress_server.", suffix=".log", delete=False)
        command = [
            os.path.join(args.build, "server", "gcvla_server"),
            "--listen", f"127.0.0.1:{self.port}",
            "--metrics_address", f"127.0.0.1:{self.metrics_port}",
            "--max_queue_size", str(args.max_queue_size),
            "--max_concurrent_streams", str(args.max_concurrent_streams),
        ] + (["--model_dir", args.model_dir] if args.model_dir else [])
        self.command = command
        self.env = dict(e.split("=", 1) for e in args.server_env.split())
        self.process = subprocess.Popen(
            command, stdout=subprocess.DEVNULL, stderr=self.log,
            env={**os.environ, **self.env})

    def stop(self):
        self.process.terminate()
        try:
            return self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()


def loadgen(args, server, extra, name):
    """Runs gcvla_loadgen; returns (result JSON, progress rows, start, end)."""
    out = os.path.join(tempfile.gettempdir(), f"gcvla_stress_{name}.json")
    command = [
        os.path.join(args.build, "client", "loadgen", "gcvla_loadgen"),
        "--target", f"127.0.0.1:{server.port}", "--json", out,
        "--image_encoding", args.image_encoding,
        "--image_size", str(args.image_size),
        "--timeout_ms", str(args.timeout_ms),
    ] + extra
    start = time.monotonic()
    done = subprocess.run(command, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    end = time.monotonic()
    if done.returncode != 0:
        sys.exit(f"stress: {' '.join(command)} failed:\n{done.stderr}")
    progress = []
    for line in done.stderr.splitlines():
        m = PROGRESS.search(line)
        if m:
            progress.append({
                "t_s": float(m.group(1)), "warmup": bool(m.group(2)),
                "ok_last_s": int(m.group(5)), "p50_ms": float(m.group(6)),
                "p99_ms": float(m.group(7)), "failed_total": int(m.group(4))})
    with open(out) as f:
        return json.load(f), progress, start, end


def capacity(args, server):
    concurrency = 2 * args.max_batch_size
    result, _, _, _ = loadgen(
        args, server, ["--concurrency", str(concurrency), "--warmup_s", "2",
                       "--duration_s", str(args.capacity_s), "--quiet"],
        "capacity")
    if result["requests"]["failed"]:
        sys.exit(f"stress: capacity run had errors: {result['errors_by_code']}")
    return result


def summary(result):
    return {
        "throughput_rps": round(result["throughput_rps"], 1),
        "requests": result["requests"],
        "errors_by_code": result["errors_by_code"],
        "latency_ms": {k: result["latency_us"][k] / 1000.0
                       for k in ("p50", "p99", "max")},
        "error_latency_ms": {
            code: {k: s[k] / 1000.0 for k in ("p50", "p99", "max")}
            for code, s in result["error_latency_us"].items()},
        "mean_batch_size": round(result["server"]["mean_batch_size"], 2),
    }


def run_overload(args, server, rss, base, answered):
    cap = base["throughput_rps"]
    rate = 3 * cap
    warmup_s = 1.0
    before = rss.now()
    over, _, over_start, over_end = loadgen(
        args, server,
        ["--rate_rps", f"{rate:.1f}", "--concurrency", str(args.open_in_flight),
         "--warmup_s", str(warmup_s), "--duration_s", str(args.overload_s)],
        "overload")
    during = rss.between(before, rss.now())
    # The open loop stops sending at start + warm-up + duration; the run
    # ends once the requests still in flight are answered.
    stopped_sending = over_start + warmup_s + args.overload_s
    after, progress, rec_start, _ = loadgen(
        args, server,
        ["--concurrency", str(2 * args.max_batch_size), "--warmup_s", "0",
         "--duration_s", str(args.recovery_s)],
        "recovery")
    # The server's own answer rate, over 1 s windows stepped by 0.25 s:
    # during the overload (goodput), and from the last send on until it is
    # back at 90 % of capacity (it first drains the accepted backlog, then
    # serves the closed loop).
    t_stop = stopped_sending - rss.start_time
    t_over = over_start + warmup_s - rss.start_time
    goodput = answered.rate(t_over, t_stop)
    recovered_at = None
    t = t_stop
    while t < t_stop + args.recovery_s + 5:
        r = answered.rate(t, t + 1.0)
        if r is not None and r >= 0.9 * cap:
            recovered_at = t + 1.0 - t_stop
            break
        t += 0.25
    return {
        "target_rate_rps": round(rate, 1),
        "open_loop_max_in_flight": args.open_in_flight,
        "seconds": args.overload_s,
        "overload": summary(over),
        "server_answers_per_s_during": (
            None if goodput is None else round(goodput, 1)),
        "refused_share": round(
            over["errors_by_code"].get("RESOURCE_EXHAUSTED", 0)
            / max(1, over["requests"]["sent"]), 3),
        "answered_in_s_after_last_send": round(over_end - stopped_sending, 2),
        "recovery": {
            # the end of the first 1 s window, after the last send, in
            # which the server answered >= 90 % of capacity
            "seconds_until_90pct_throughput": (
                None if recovered_at is None else round(recovered_at, 2)),
            "per_second_ok": [r["ok_last_s"] for r in progress],
            "closed_loop": summary(after),
        },
        "rss_mib": {
            "before": round(during[0], 1) if during else None,
            "max_during": round(max(during), 1) if during else None,
            "after": round(rss_mib(server.process.pid), 1),
        },
    }


def run_soak(args, server, rss, base, answered):
    rate = 0.8 * base["throughput_rps"]
    start = rss.now()
    result, progress, _, _ = loadgen(
        args, server,
        ["--rate_rps", f"{rate:.1f}", "--concurrency", str(args.open_in_flight),
         "--warmup_s", "5", "--duration_s", str(args.soak_s)],
        "soak")
    samples = [(t - start, mib) for t, mib in rss.samples if t >= start]
    measured = [r for r in progress if not r["warmup"]]
    minutes = []
    for m in range(int(args.soak_s // 60)):
        rows = [r for r in measured if 60 * m <= r["t_s"] - 5 < 60 * (m + 1)]
        if rows:
            minutes.append({
                "minute": m + 1,
                "ok_per_s": round(statistics.mean(r["ok_last_s"] for r in rows),
                                  1),
                "p50_ms_median": statistics.median(r["p50_ms"] for r in rows),
                "p99_ms_median": statistics.median(r["p99_ms"] for r in rows),
                "p99_ms_max": max(r["p99_ms"] for r in rows),
            })
    first_minute = [mib for t, mib in samples if 60 <= t < 70]
    last = [mib for t, mib in samples[-100:]]
    growth = (statistics.mean(last) / statistics.mean(first_minute) - 1
              if first_minute and last else None)
    return {
        "target_rate_rps": round(rate, 1),
        "seconds": args.soak_s,
        "soak": summary(result),
        "per_minute": minutes,
        "rss_mib": {
            "at_1_min": round(statistics.mean(first_minute), 1)
            if first_minute else None,
            "at_end": round(statistics.mean(last), 1) if last else None,
            "max": round(max(m for _, m in samples), 1) if samples else None,
            "growth_after_1_min": None if growth is None else round(growth, 4),
        },
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("mode", choices=["overload", "soak"])
    parser.add_argument("--build", default="build")
    parser.add_argument("--model_dir", default="",
                        help="package to serve; default: the embedded tiny")
    parser.add_argument("--out", default="docs/reliability")
    parser.add_argument("--max_batch_size", type=int, default=16,
                        help="the server's (its default)")
    parser.add_argument("--max_queue_size", type=int, default=64,
                        help="queue bound given to the server")
    parser.add_argument("--open_in_flight", type=int, default=512,
                        help="open loop: most requests in flight")
    # gcvla_loadgen sends everything over one HTTP/2 connection, a fleet over
    # one per robot. Past the server's streams-per-connection limit (64 by
    # default) gRPC holds the excess in the client's transport, where the
    # server can neither see nor refuse it: it waits there until its
    # deadline. Room for every in-flight request puts them before the
    # server's admission check, as many connections would.
    parser.add_argument("--max_concurrent_streams", type=int, default=1024)
    parser.add_argument("--image_encoding", default="jpeg")
    parser.add_argument("--image_size", type=int, default=224)
    parser.add_argument("--timeout_ms", type=int, default=5000)
    parser.add_argument("--capacity_s", type=float, default=8)
    parser.add_argument("--overload_s", type=float, default=20)
    parser.add_argument("--recovery_s", type=float, default=6)
    parser.add_argument("--soak_s", type=float, default=600)
    # gcvla_server sets its own threads and malloc arenas (issue #11: with
    # glibc's and OpenBLAS's defaults a full batch of 16 took 180 ms or
    # 860 ms depending on what ran before), so nothing is needed here.
    parser.add_argument("--server_env", default="",
                        help="NAME=VALUE ... for the server's environment")
    args = parser.parse_args()

    started_at = datetime.datetime.now(datetime.timezone.utc).isoformat(
        timespec="seconds")
    server = Server(args)
    rss = RssSampler(server.process.pid)
    rss.start()
    answered = AnsweredSampler(server.metrics_port, rss.start_time)
    answered.start()
    try:
        base = summary(capacity(args, server))
        run = run_overload if args.mode == "overload" else run_soak
        report = {"mode": args.mode, "server_command": server.command[1:],
                  "server_env": server.env,
                  "load": {"image_encoding": args.image_encoding,
                           "image_size": args.image_size,
                           "timeout_ms": args.timeout_ms},
                  "machine": f"{os.cpu_count()} cores, "
                             f"{open('/proc/loadavg').read().split()[0]} load",
                  "started_at": started_at,
                  "capacity": base}
        report.update(run(args, server, rss, base, answered))
    finally:
        rss.stopped.set()
        answered.stopped.set()
        code = server.stop()
    report["server_exit_code"] = code
    with open(server.log.name) as f:
        report["server_final_line"] = f.read().strip().splitlines()[-1]
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, f"{args.mode}.json")
    with open(path, "w") as f:
        json.dump(report, f, indent=2)
        f.write("\n")
    print(json.dumps(report, indent=2))
    print(f"stress: wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
