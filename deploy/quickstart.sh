#!/usr/bin/env bash
# The main job: install what is missing, build, start gcvla_server on its
# embedded default (tiny) model, run a short client episode against it, and
# stop the server with SIGTERM (graceful drain).
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/install-deps.sh
cmake -S . -B build -G Ninja
cmake --build build -j2 --target gcvla_server gcvla_client gcvla-model

address="127.0.0.1:${GCVLA_PORT:-50051}"
build/server/gcvla_server --listen "$address" &
server_pid=$!
trap 'kill "$server_pid" 2>/dev/null || true' EXIT

for _ in $(seq 1 120); do
  if build/client/gcvla_client --address "$address" --info > /dev/null 2>&1; then break; fi
  sleep 0.5
done
build/client/gcvla_client --address "$address" --info
build/client/gcvla_client --address "$address" --episode_id quickstart \
  --instruction "put the red block in the bowl" --steps 5

kill -TERM "$server_pid"
wait "$server_pid"
trap - EXIT
echo "quickstart: server drained and exited cleanly"
