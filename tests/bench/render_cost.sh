#!/usr/bin/env bash
# CPU time gcvla_sim takes to render the two views the eval runner sends
# (head, wrist_left) at each image size: timeit -p (time.process_time),
# best of 5, on the first initial state of tabletop/reach_red_cube. Prints
# the machine, the date and the load before and after, then one line per
# size; docs/eval/render_cost.txt is its output.
#   tests/bench/render_cost.sh [SIZES...] > docs/eval/render_cost.txt
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
SIZES=("$@"); [ ${#SIZES[@]} -gt 0 ] || SIZES=(32 64 128 224)
echo "# tests/bench/render_cost.sh ${SIZES[*]}: CPU ms per render_views(scene, size) call, two views"
echo "# machine: $(nproc) vCPU $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(date -u +%Y-%m-%dT%H:%M:%SZ)"
echo "# load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
for s in "${SIZES[@]}"; do
  printf 'size %s: ' "$s"
  PYTHONPATH="$ROOT/sim" /usr/bin/python3 -m timeit -p -s \
    "from gcvla_sim import render, tasks; scene = tasks.all_tasks()[0].initial_state(0)" \
    "render.render_views(scene, $s)"
done
echo "# load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
