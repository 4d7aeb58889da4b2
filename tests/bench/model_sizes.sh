#!/usr/bin/env bash
# Parameters and file sizes of the shipped configs' seed-0 packages
# (README.md "Model packages"): gcvla-model init, then inspect's total and
# the package files' bytes. init is deterministic, so the numbers are the
# same on every machine; docs/measured/model_sizes.txt is its output.
#   tests/bench/model_sizes.sh [CONFIGS...] > docs/measured/model_sizes.txt
#     (BUILD_DIR, default build)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
B="${BUILD_DIR:-$ROOT/build}"
CONFIGS=("$@"); [ ${#CONFIGS[@]} -gt 0 ] || CONFIGS=(tiny small base)
TMP="$(mktemp -d)"; trap 'rm -rf "$TMP"' EXIT
echo "# tests/bench/model_sizes.sh ${CONFIGS[*]}: gcvla-model init --seed 0, inspect, file bytes"
echo "# $(date -u +%Y-%m-%dT%H:%M:%SZ), commit $(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo unknown)"
for c in "${CONFIGS[@]}"; do
  echo "== $c"
  "$B/models/gcvla-model" init --config "$ROOT/models/configs/$c.json" \
    --seed 0 --out "$TMP/$c" >/dev/null
  "$B/models/gcvla-model" inspect "$TMP/$c" | grep -E "^fingerprint|^  total"
  (cd "$TMP/$c" && du -b model.safetensors config.json manifest.json)
  rm -rf "${TMP:?}/$c"
done
