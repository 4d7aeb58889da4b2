#!/usr/bin/env bash
# Served C = 1 overhead with raw 32x32 RGB8 views on the embedded tiny model
# (issue #29, item 6): one fp32 server (eager, --max_batch_size 16, one
# worker), ROUNDS rounds of served_overhead_bench (the Act call, its
# ServerTiming, the door floors, protobuf codec times), the same with no
# door calls between the Acts (--floors=false), and gcvla_loadgen
# --concurrency 1 --image_encoding rgb8 (what docs/BENCHMARKS.md's targets
# read), alternated. Writes docs/measured/served_overhead_tiny_c1.json
# (every run, and the load average before each); docs/BENCHMARKS.md
# "Served C = 1 overhead" reads it.
#
#   tests/bench/served_overhead.sh          (BUILD_DIR, default build)
set -euo pipefail

ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
BUILD="${BUILD_DIR:-$ROOT/build}"
OUT="${OUT_DIR:-$ROOT/docs/measured}/served_overhead_tiny_c1.json"
ROUNDS="${ROUNDS:-3}"
REQUESTS="${REQUESTS:-1000}"
WORK="$(mktemp -d /tmp/gcvla_served_overhead.XXXXXX)"
SERVER_PID=""
cleanup() {
  if [ -n "$SERVER_PID" ]; then
    kill -TERM "$SERVER_PID" 2>/dev/null || true
    wait "$SERVER_PID" 2>/dev/null || true
  fi
  rm -rf "$WORK"
}
trap cleanup EXIT INT TERM

"$BUILD/server/gcvla_server" --listen 127.0.0.1:0 --metrics_address= \
  --max_batch_size 16 --batching eager --num_workers 1 >"$WORK/server.log" 2>&1 &
SERVER_PID=$!
for _ in $(seq 1 600); do
  grep -q "listening on" "$WORK/server.log" && break
  sleep 0.2
done
PORT=$(grep -o "(port [0-9]*)" "$WORK/server.log" | grep -o "[0-9]*")
TARGET="127.0.0.1:$PORT"

for r in $(seq 1 "$ROUNDS"); do
  cut -d' ' -f1-3 /proc/loadavg >"$WORK/load_bench_$r"
  "$BUILD/tests/bench/served_overhead_bench" --target "$TARGET" \
    --requests "$REQUESTS" --warmup 100 --json "$WORK/bench_$r.json" >/dev/null
  cut -d' ' -f1-3 /proc/loadavg >"$WORK/load_alone_$r"
  "$BUILD/tests/bench/served_overhead_bench" --target "$TARGET" \
    --requests "$REQUESTS" --warmup 100 --floors=false \
    --json "$WORK/alone_$r.json" >/dev/null
  cut -d' ' -f1-3 /proc/loadavg >"$WORK/load_loadgen_$r"
  "$BUILD/client/loadgen/gcvla_loadgen" --target "$TARGET" --concurrency 1 \
    --image_encoding rgb8 --image_size 32 --requests "$REQUESTS" \
    --duration_s 0 --warmup_s 1 --quiet --json "$WORK/loadgen_$r.json" \
    >/dev/null
done

/usr/bin/python3 - "$WORK" "$ROUNDS" "$OUT" <<'EOF'
import json, sys, time
work, rounds, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
def load(name):
    with open(f"{work}/{name}") as f:
        return f.read().strip() if name.startswith("load_") else json.load(f)
result = {
    "command": "tests/bench/served_overhead.sh",
    "started_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    "server": "gcvla_server (embedded tiny, fp32) --max_batch_size 16 "
              "--batching eager --num_workers 1",
    "rounds": [{"bench": load(f"bench_{r}.json"),
                "bench_load_average": load(f"load_bench_{r}"),
                "bench_act_alone": load(f"alone_{r}.json"),
                "bench_act_alone_load_average": load(f"load_alone_{r}"),
                "loadgen": load(f"loadgen_{r}.json"),
                "loadgen_load_average": load(f"load_loadgen_{r}")}
               for r in range(1, rounds + 1)]}
with open(out, "w") as f:
    json.dump(result, f, indent=1)
    f.write("\n")
print(f"served_overhead: wrote {out}")
EOF
