#!/usr/bin/env bash
# Resident memory of gcvla_server after warm-up and N streamed steps of one
# gcvla_client episode (docs/DEPLOY.md sizes the pod's memory with it).
# Extra arguments go to the server (default: the embedded tiny model).
# Prints the machine, date and load, then VmRSS and VmHWM from /proc;
# docs/reliability/server_rss.txt is its output.
#   tests/bench/server_rss.sh [SERVER_FLAGS...] > docs/reliability/server_rss.txt
#     (BUILD_DIR, default build; STEPS, default 20)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
B="${BUILD_DIR:-$ROOT/build}"; STEPS=${STEPS:-20}
PORT=$(/usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
"$B/server/gcvla_server" --listen "127.0.0.1:$PORT" --metrics_address= "$@" \
  >/dev/null 2>&1 &
PID=$!
trap 'kill "$PID" 2>/dev/null; wait "$PID" 2>/dev/null || true' EXIT
CPU="$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
COMMIT="$(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo unknown)"
echo "# tests/bench/server_rss.sh $*: gcvla_server RSS after warm-up and" \
  "$STEPS streamed steps"
echo "# machine: $(nproc) vCPU $CPU, $(date -u +%Y-%m-%dT%H:%M:%SZ)," \
  "load average $(cut -d' ' -f1-3 /proc/loadavg); checkout $COMMIT," \
  "binaries from $B"
"$B/client/gcvla_client" --address "127.0.0.1:$PORT" \
  --wait_for_serving_ms 120000 --steps "$STEPS" --stream >/dev/null

grep -E '^Vm(RSS|HWM)' "/proc/$PID/status"
