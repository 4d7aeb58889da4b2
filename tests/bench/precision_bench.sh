#!/usr/bin/env bash
# fp32 against bf16 (--precision), same run: the in-process cost per request
# at batch 1, 4 and 16 for tiny, small and base (inprocess_bench
# --precisions fp32,bf16: each batch size in each precision in turn, with the
# fp32 and bf16 1024^3 probes and the ISA peak), served closed-loop
# throughput at C = 16 for tiny and small (gcvla_loadgen against an fp32 and
# a bf16 server, alternated ROUNDS times), and base's server RSS in each
# precision (server_rss.sh). Writes docs/measured/precision_*.json and
# precision_rss_base_*.txt; docs/BENCHMARKS.md "Precision" reads them.
#
#   tests/bench/precision_bench.sh          (BUILD_DIR, default build)
#   CONFIGS=tiny SERVED=tiny tests/bench/precision_bench.sh   # quicker
set -euo pipefail

ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
BUILD="${BUILD_DIR:-$ROOT/build}"
OUT="${OUT_DIR:-$ROOT/docs/measured}"
CONFIGS="${CONFIGS:-tiny small base}"
SERVED="${SERVED:-tiny small}"
ROUNDS="${ROUNDS:-2}"
POINT_S="${POINT_S:-4}"
PKGS="$(mktemp -d /tmp/gcvla_precision_bench.XXXXXX)"
SERVER_PID=""
cleanup() {
  if [ -n "$SERVER_PID" ]; then
    kill -TERM "$SERVER_PID" 2>/dev/null || true
    wait "$SERVER_PID" 2>/dev/null || true
  fi
  SERVER_PID=""
}
trap 'cleanup; rm -rf "$PKGS"' EXIT INT TERM
log() { echo "precision_bench: $*" >&2; }
make_package() {
  "$BUILD/models/gcvla-model" init --config "$ROOT/models/configs/$1.json" \
    --seed 0 --out "$PKGS/$1" >/dev/null
  echo "$PKGS/$1"
}
. "$ROOT/tests/bench/bench_run.sh"

mkdir -p "$OUT"
for config in $CONFIGS; do
  pkg="$(make_package "$config")"
  iterations=3; min_time=1
  if [ "$config" = base ]; then iterations=1; min_time=0; fi
  log "$config: in-process fp32 and bf16, load $(cut -d' ' -f1 /proc/loadavg)"
  "$BUILD/tests/bench/inprocess_bench" --model_dir "$pkg" \
    --precisions fp32,bf16 --batch_sizes 1,4,16 --min_time_s "$min_time" \
    --min_iterations "$iterations" >"$PKGS/inproc.json"
  stamp_run "$PKGS/inproc.json" "$OUT/precision_inprocess_$config.json" \
    "$(run_header)" "tests/bench/precision_bench.sh (inprocess_bench --precisions fp32,bf16 --batch_sizes 1,4,16)"
done

for config in $SERVED; do
  pkg="$PKGS/$config"; [ -d "$pkg" ] || pkg="$(make_package "$config")"
  runs=()
  for round in $(seq "$ROUNDS"); do
    for precision in fp32 bf16; do
      port="$(free_port)"
      "$BUILD/server/gcvla_server" --model_dir "$pkg" --listen "127.0.0.1:$port" \
        --metrics_address= --precision "$precision" --max_batch_size 16 \
        --max_queue_size 256 --num_workers 1 >"$PKGS/server.log" 2>&1 &
      SERVER_PID=$!
      log "$config: served C=16 $precision round $round"
      "$BUILD/client/loadgen/gcvla_loadgen" --target "127.0.0.1:$port" \
        --concurrency 16 --duration_s "$POINT_S" --warmup_s 2 --quiet \
        --wait_for_server_s 120 --timeout_ms 60000 \
        --json "$PKGS/served_${precision}_$round.json"
      cleanup
      runs+=("$precision" "$PKGS/served_${precision}_$round.json")
    done
  done
  /usr/bin/python3 - "$OUT/precision_served_$config.json" "$(run_header)" "${runs[@]}" <<'EOF'
import json, sys
out = {"run": json.loads(sys.argv[2]), "concurrency": 16, "rounds": []}
out["run"]["command"] = ("tests/bench/precision_bench.sh (gcvla_loadgen "
                         "--concurrency 16, fp32 and bf16 servers alternated)")
args = sys.argv[3:]
for precision, path in zip(args[::2], args[1::2]):
    out["rounds"].append({"precision": precision, "result": json.load(open(path))})
json.dump(out, open(sys.argv[1], "w"), indent=1, sort_keys=True)
EOF
done

if [[ " $CONFIGS " == *" base "* ]]; then
  for precision in fp32 bf16; do
    log "base: server RSS in $precision"
    STEPS=5 "$ROOT/tests/bench/server_rss.sh" --model_dir "$PKGS/base" \
      --precision "$precision" >"$OUT/precision_rss_base_$precision.txt"
  done
fi
log "wrote $OUT/precision_*"
