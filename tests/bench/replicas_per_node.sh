#!/usr/bin/env bash
# How to spend one node's cores (docs/DEPLOY.md, "Replicas and threads"):
# one replica with one worker and one libtorch thread, with two threads,
# with two workers, and two replicas sharing the load. Closed loop, C
# episodes (C/2 per replica), three 224x224 JPEG views per request.
#   tests/bench/replicas_per_node.sh PACKAGE_DIR   (BUILD_DIR, C, DUR, ROUNDS)
set -uo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
B="${BUILD_DIR:-$ROOT/build}"; PKG="${1:?usage: replicas_per_node.sh PACKAGE_DIR}"
C=${C:-16}; DUR=${DUR:-5}; ROUNDS=${ROUNDS:-2}
port() { /usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
# start FLAGS...: a server on a free port; sets PID and PORT.
start() {
  PORT=$(port)
  "$B/server/gcvla_server" --model_dir "$PKG" --listen "127.0.0.1:$PORT" \
    --metrics_address "127.0.0.1:$(port)" "$@" >/dev/null 2>&1 &
  PID=$!
}
lg() { $B/client/loadgen/gcvla_loadgen --target 127.0.0.1:$1 --concurrency $2 --duration_s $DUR --warmup_s 1 --quiet --wait_for_server_s 60 --timeout_ms 60000 --json $3 >/dev/null 2>&1; }
summ() { /usr/bin/python3 -c "
import json,sys
rs=[json.load(open(f)) for f in sys.argv[2:]]
rps=sum(r['throughput_rps'] for r in rs); p99=max(r['latency_us']['p99'] for r in rs)/1000; p50=max(r['latency_us']['p50'] for r in rs)/1000
print(f'{sys.argv[1]}: {rps:.1f} req/s, p50 {p50:.1f} ms, p99 {p99:.1f} ms')" "$@"; }
one() { start "$@"; lg $PORT $C $OUT/rep_a.json; kill $PID; wait $PID; }
OUT="$(mktemp -d)"; trap 'rm -rf "$OUT"' EXIT
for round in $(seq "$ROUNDS"); do
  one --intra_op_threads 1 --num_workers 1; summ "1 replica, 1 worker x 1 thread" $OUT/rep_a.json
  one --intra_op_threads 2 --num_workers 1; summ "1 replica, 1 worker x 2 threads" $OUT/rep_a.json
  one --intra_op_threads 1 --num_workers 2; summ "1 replica, 2 workers x 1 thread" $OUT/rep_a.json
  start --intra_op_threads 1; pid1=$PID; p1=$PORT
  start --intra_op_threads 1; pid2=$PID; p2=$PORT
  lg $p1 $((C/2)) $OUT/rep_b1.json & other=$!
  lg $p2 $((C/2)) $OUT/rep_b2.json; wait $other
  kill $pid1 $pid2; wait $pid1 $pid2
  summ "2 replicas x 1 thread (C/2 each)" $OUT/rep_b1.json $OUT/rep_b2.json
done
