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
. "$ROOT/tests/bench/bench_run.sh"

mkdir -p "$OUT"
if [ "$KERNELS" = 1 ]; then
  h="$(run_header)"
  "$BUILD/tests/bench/fp32_matmul_bench" --rounds 5 >"$TMP/kernels.json"
  stamp_run "$TMP/kernels.json" "$OUT/fp32_matmul_kernels.json" "$h"
fi
for config in $CONFIGS; do
  h="$(run_header)"
  "$BUILD/tests/bench/inprocess_bench" --config "$config" \
    --fp32_matmuls openblas,auto,openblas,auto --batch_sizes 1,16 \
    --min_time_s 1 --min_iterations 3 >"$TMP/inproc.json"
  stamp_run "$TMP/inproc.json" "$OUT/fp32_matmul_inprocess_$config.json" "$h"
done
