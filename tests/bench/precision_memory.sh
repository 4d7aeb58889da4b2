#!/usr/bin/env bash
# Where the base config's resident memory goes, per precision: gcvla_server's
# VmRSS once the model is loaded (the "warming up" line), after the warm-up
# (batches of 1 and of --max_batch_size), and after SECONDS of gcvla_loadgen
# at C = 16; then, where heaptrack is installed (Debian's heaptrack), the
# peak of live heap memory (malloc'd and not yet freed: what glibc's
# retention and fragmentation add on top is the rest of VmRSS) after the
# load and over the warm-up. Prints one line per measurement;
# docs/measured/precision_memory_base_*.txt is its output.
#   tests/bench/precision_memory.sh > docs/measured/precision_memory_base_DATE.txt
#     (BUILD_DIR, default build; SECONDS_AT_LOAD, default 20)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
. "$ROOT/tests/bench/bench_run.sh"
B="${BUILD_DIR:-$ROOT/build}"
LOAD_S="${SECONDS_AT_LOAD:-20}"
WORK="$(mktemp -d /tmp/gcvla_precision_memory.XXXXXX)"
PID=""
cleanup() {
  if [ -n "$PID" ]; then kill "$PID" 2>/dev/null || true; wait "$PID" 2>/dev/null || true; fi
  PID=""
}
trap 'cleanup; rm -rf "$WORK"' EXIT INT TERM
rss_kib() { sed -n 's/^VmRSS:[[:space:]]*\([0-9]*\) kB/\1/p' "/proc/$1/status"; }
wait_for() {  # wait_for LOG TEXT: until the server's log has TEXT
  until grep -q "$2" "$1"; do
    if grep -q "failed" "$1"; then cat "$1" >&2; exit 1; fi
    sleep 0.05
  done
}

"$B/models/gcvla-model" init --config "$ROOT/models/configs/base.json" \
  --seed 0 --out "$WORK/base" >/dev/null
echo "# tests/bench/precision_memory.sh: base, gcvla_server defaults" \
  "(--max_batch_size 16); VmRSS in KiB"
echo "# machine: $(nproc) vCPU $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)," \
  "$(date -u +%Y-%m-%dT%H:%M:%SZ), load average $(cut -d' ' -f1-3 /proc/loadavg);" \
  "checkout $(git -C "$ROOT" rev-parse --short HEAD)"
for precision in fp32 bf16; do
  port="$(free_port)"
  log="$WORK/server_$precision.log"
  : >"$log"
  "$B/server/gcvla_server" --model_dir "$WORK/base" --listen "127.0.0.1:$port" \
    --metrics_address= --precision "$precision" >"$log" 2>&1 &
  PID=$!
  wait_for "$log" "warming up"
  echo "$precision rss_after_load_kib $(rss_kib "$PID")"
  wait_for "$log" "SERVING"
  echo "$precision rss_after_warmup_kib $(rss_kib "$PID")"
  "$B/client/loadgen/gcvla_loadgen" --target "127.0.0.1:$port" \
    --concurrency 16 --duration_s "$LOAD_S" --warmup_s 0 --quiet \
    --timeout_ms 120000 >/dev/null
  echo "$precision rss_after_${LOAD_S}s_at_c16_kib $(rss_kib "$PID")"
  cleanup
done
if ! command -v heaptrack >/dev/null; then
  echo "# heaptrack is not installed: no live-heap peaks"
  exit 0
fi
for precision in fp32 bf16; do
  log="$WORK/heaptrack_$precision.log"
  : >"$log"
  start="$(date +%s.%N)"
  heaptrack -o "$WORK/ht_$precision" "$B/server/gcvla_server" \
    --model_dir "$WORK/base" --listen "127.0.0.1:$(free_port)" \
    --metrics_address= --precision "$precision" >"$log" 2>&1 &
  PID=$!
  wait_for "$log" "warming up"
  loaded="$(date +%s.%N)"
  wait_for "$log" "SERVING"
  # $PID is heaptrack's; the server is its child.
  pkill -INT -P "$PID" || true
  wait "$PID" 2>/dev/null || true
  PID=""
  heaptrack_print -f "$WORK/ht_$precision.zst" -M "$WORK/massif_$precision" \
    --print-peaks=0 --print-allocators=0 --print-leaks=0 \
    --print-temporary=0 >/dev/null
  # massif snapshots: time= (s since the start) and mem_heap_B= (live heap
  # bytes); split where the log said "warming up".
  /usr/bin/python3 - "$precision" "$WORK/massif_$precision" "$start" "$loaded" <<'PY'
import sys
precision, path, start, loaded = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
boundary, snapshots, t = loaded - start, [], None
for line in open(path):
    if line.startswith("time="):
        t = float(line.split("=")[1])
    elif line.startswith("mem_heap_B=") and t is not None:
        snapshots.append((t, int(line.split("=")[1]) // 1024))
load = [kib for t, kib in snapshots if t < boundary]
warm = [kib for t, kib in snapshots if t >= boundary]
print(precision, "heap_peak_during_load_kib", max(load))
print(precision, "heap_after_load_kib", load[-1])
print(precision, "heap_peak_over_warmup_kib", max(warm))
PY
done
