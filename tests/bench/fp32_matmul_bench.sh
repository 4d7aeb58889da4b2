#!/usr/bin/env bash
# fp32 matmul kernels, OpenBLAS against oneDNN (issue #29 item 3), one
# thread: per shape class (fp32_matmul_bench: the issue's GEMM table and
# every Linear shape of tiny, small and base at batch 1 and 16) and end to
# end (inprocess_bench --fp32_matmuls openblas,auto,openblas,auto: each
# batch size under each kernel choice in turn, in one process, twice).
# Writes docs/measured/fp32_matmul_kernels.json and
# fp32_matmul_inprocess_{tiny,small}.json; docs/BENCHMARKS.md "fp32 matmul
# kernels" reads them (tests/bench/bench_report.py fp32_matmul_section).
#
#   tests/bench/fp32_matmul_bench.sh            (BUILD_DIR, default build)
#   KERNELS=0 tests/bench/fp32_matmul_bench.sh  # end to end only
set -euo pipefail

ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
BUILD="${BUILD_DIR:-$ROOT/build}"
OUT="${OUT_DIR:-$ROOT/docs/measured}"
CONFIGS="${CONFIGS:-tiny small}"
KERNELS="${KERNELS:-1}"
TMP="$(mktemp -d /tmp/gcvla_fp32_matmul_bench.XXXXXX)"
trap 'rm -rf "$TMP"' EXIT
header() {
  echo "{\"machine\": \"$(nproc) vCPU $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)\"," \
    "\"date\": \"$(date -u +%Y-%m-%dT%H:%M:%SZ)\"," \
    "\"load_average\": \"$(cut -d' ' -f1-3 /proc/loadavg)\"," \
    "\"commit\": \"$(git -C "$ROOT" rev-parse --short HEAD)\"}"
}
with_header() {  # JSON file, header, output
  /usr/bin/python3 - "$@" <<'PY'
import json, sys
data = json.load(open(sys.argv[1]))
data["run"] = json.loads(sys.argv[2])
json.dump(data, open(sys.argv[3], "w"), indent=1)
PY
}

mkdir -p "$OUT"
if [ "$KERNELS" = 1 ]; then
  h="$(header)"
  "$BUILD/tests/bench/fp32_matmul_bench" --rounds 5 >"$TMP/kernels.json"
  with_header "$TMP/kernels.json" "$h" "$OUT/fp32_matmul_kernels.json"
fi
for config in $CONFIGS; do
  h="$(header)"
  "$BUILD/tests/bench/inprocess_bench" --config "$config" \
    --fp32_matmuls openblas,auto,openblas,auto --batch_sizes 1,16 \
    --min_time_s 1 --min_iterations 3 >"$TMP/inproc.json"
  with_header "$TMP/inproc.json" "$h" "$OUT/fp32_matmul_inprocess_$config.json"
done
