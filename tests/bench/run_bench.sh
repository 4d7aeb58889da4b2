#!/usr/bin/env bash
# Serving benchmarks: builds Release, makes the tiny and small packages, and
# for each runs the in-process baseline (PolicyModel::Act alone), a
# closed-loop concurrency sweep against gcvla_server with eager batching,
# with the fixed-delay rule and with --max_batch_size=1, the real-time
# chunking rows in-process (cost per request by RTC mode at batch 1 and 16),
# a C=1 point with raw
# input for each, and Act vs StreamActions at C=16; base runs in-process
# only. Then writes docs/BENCHMARKS.md, docs/bench_concurrency.png and
# docs/bench_batch_cost.png (tests/bench/bench_report.py).
# About 10-15 minutes on 2 cores. Every server it starts is killed on exit.
#
#   tests/bench/run_bench.sh                 # everything
#   POINT_S=2 CONFIGS=tiny tests/bench/run_bench.sh   # quicker
set -euo pipefail

ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
. "$ROOT/tests/bench/bench_run.sh"
BUILD="${BUILD_DIR:-$ROOT/build-load}"
OUT="${OUT_DIR:-$BUILD/bench_results}"
CONFIGS="${CONFIGS:-tiny small}"
SWEEP="${SWEEP:-1,2,4,8,16,32,64}"
POINT_S="${POINT_S:-3}"      # measured seconds per sweep point
WARMUP_S="${WARMUP_S:-1}"
# small answers 16 episodes in ~3 s on 2 cores: past C=16 one closed-loop
# cycle outlasts a short window, so its sweep stops there and warms longer
# (a window shorter than one cycle measures nothing).
SMALL_SWEEP="${SMALL_SWEEP:-1,2,4,8,16}"
SMALL_WARMUP_S="${SMALL_WARMUP_S:-4}"
MAX_BATCH="${MAX_BATCH:-16}"
QUEUE_DELAY_US="${QUEUE_DELAY_US:-2000}"
JOBS="${JOBS:-2}"
BASE_BATCHES="${BASE_BATCHES-1,4}"   # empty: skip the base in-process run

SERVER_PID=""
cleanup() {
  if [ -n "$SERVER_PID" ] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill -TERM "$SERVER_PID" 2>/dev/null || true
    sleep 1
    kill -KILL "$SERVER_PID" 2>/dev/null || true
    wait "$SERVER_PID" 2>/dev/null || true
  fi
  SERVER_PID=""
}
trap cleanup EXIT INT TERM

log() { echo "run_bench: $*" >&2; }


# start_server PACKAGE MAX_BATCH POLICY LOG: starts gcvla_server, sets PORT.
start_server() {
  cleanup
  PORT="$(free_port)"
  "$BUILD/server/gcvla_server" --model_dir "$1" --listen "127.0.0.1:$PORT" \
    --metrics_address "127.0.0.1:$(free_port)" \
    --max_batch_size "$2" --batching "$3" \
    --max_queue_delay_us "$QUEUE_DELAY_US" \
    --max_queue_size 256 --num_workers 1 >"$4" 2>&1 &
  SERVER_PID=$!
  log "gcvla_server pid $SERVER_PID on port $PORT (max_batch_size=$2, batching=$3)"
}

# make_package CONFIG: a fresh seed-0 package of a shipped config in $OUT;
# prints its directory.
make_package() {
  local pkg="$OUT/pkg_$1"
  rm -rf "$pkg"
  "$BUILD/models/gcvla-model" init --config "$ROOT/models/configs/$1.json" \
    --seed 0 --out "$pkg" >/dev/null
  echo "$pkg"
}

loadgen() {
  "$BUILD/client/loadgen/gcvla_loadgen" --target "127.0.0.1:$PORT" \
    --duration_s "$POINT_S" --warmup_s "$warmup_s" --quiet \
    --wait_for_server_s 120 --timeout_ms 60000 "$@"
}

log "building Release in $BUILD"
cmake -S "$ROOT" -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
ninja -C "$BUILD" -j"$JOBS" gcvla_server gcvla-model gcvla_loadgen \
  inprocess_bench model_bench >/dev/null
mkdir -p "$OUT"
START_S=$SECONDS

for config in $CONFIGS; do
  sweep="$SWEEP"
  warmup_s="$WARMUP_S"
  if [ "$config" = small ]; then
    sweep="$SMALL_SWEEP"
    warmup_s="$SMALL_WARMUP_S"
  fi
  pkg="$(make_package "$config")"
  log "$config: in-process baseline"
  "$BUILD/tests/bench/inprocess_bench" --model_dir "$pkg" --min_time_s 1 \
    --min_iterations 3 >"$OUT/inprocess_$config.json"
  log "$config: in-process real-time chunking rows"
  "$BUILD/tests/bench/inprocess_bench" --config "$config" --batch_sizes= \
    --rtc_modes off,guided,guided_hard,prefix --rtc_batch_sizes 1,16 \
    --min_time_s 1 --min_iterations 3 >"$OUT/inprocess_rtc_$config.json"

  # Three servers: eager batching (the default), the fixed-delay rule, and
  # no batching. Each gets the JPEG sweep and a C=1 point with raw RGB8 at
  # the model's image size (no decode, no resize).
  image_size="$(/usr/bin/python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["image"]["size"])' "$pkg/config.json")"
  for server in eager fixed_delay unbatched; do
    max_batch="$MAX_BATCH"; policy="$server"
    if [ "$server" = unbatched ]; then max_batch=1; policy=eager; fi
    start_server "$pkg" "$max_batch" "$policy" "$OUT/server_${config}_${server}.log"
    log "$config: sweep $sweep, $server"
    loadgen --sweep "$sweep" --json "$OUT/sweep_${config}_${server}.json"
    loadgen --concurrency 1 --image_encoding rgb8 --image_size "$image_size" \
      --json "$OUT/raw_${config}_${server}.json"
    if [ "$server" = eager ]; then
      log "$config: Act vs StreamActions at C=16"
      loadgen --concurrency 16 --json "$OUT/act_${config}_c16.json"
      loadgen --concurrency 16 --stream --json "$OUT/stream_${config}_c16.json"
    fi
  done
  cleanup
done

# base: in-process only (one request is ~140 GFLOP, seconds on 2 cores).
if [ -n "$BASE_BATCHES" ]; then
  pkg="$(make_package base)"
  log "base: in-process, batches $BASE_BATCHES"
  "$BUILD/tests/bench/inprocess_bench" --model_dir "$pkg" --min_time_s 0 \
    --min_iterations 1 --batch_sizes "$BASE_BATCHES" >"$OUT/inprocess_base.json"
  rm -rf "$pkg"
fi

log "model_bench"
"$BUILD/tests/bench/model_bench" --benchmark_min_time=0.5 \
  --benchmark_format=json >"$OUT/model_bench.json" 2>/dev/null

log "report (benchmarks took $((SECONDS - START_S)) s)"
/usr/bin/python3 "$ROOT/tests/bench/bench_report.py" --results "$OUT" \
  --configs "$CONFIGS" --max_batch "$MAX_BATCH" \
  --queue_delay_us "$QUEUE_DELAY_US" --point_s "$POINT_S" \
  --warmup_s "$WARMUP_S" --sweep "$SWEEP (small: $SMALL_SWEEP, warm-up $SMALL_WARMUP_S s)" \
  --elapsed_s "$((SECONDS - START_S))" \
  --markdown "$ROOT/docs/BENCHMARKS.md" --plot "$ROOT/docs/bench_concurrency.png" \
  --cost_plot "$ROOT/docs/bench_batch_cost.png"
log "wrote docs/BENCHMARKS.md, docs/bench_concurrency.png and docs/bench_batch_cost.png"
