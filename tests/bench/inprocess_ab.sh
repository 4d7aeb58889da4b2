#!/usr/bin/env bash
# Two builds of inprocess_bench against each other in one run: for each
# config, BEFORE and AFTER alternate ROUNDS times (so drift in the machine's
# load falls on both), each measuring --precisions fp32,bf16 at
# --batch_sizes 1,16. Writes OUT (JSON): the run header, both binaries'
# commits and every round's rows; ratios are the reader's (after / before
# of the best round each).
#
#   BEFORE=/path/to/old/build AFTER=build OUT=docs/measured/x.json \
#     tests/bench/inprocess_ab.sh          (CONFIGS, default "tiny small")
set -euo pipefail

ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
: "${BEFORE:?BEFORE=the build dir to compare against}"
AFTER="${AFTER:-$ROOT/build}"
: "${OUT:?OUT=the JSON file to write}"
CONFIGS="${CONFIGS:-tiny small}"
ROUNDS="${ROUNDS:-2}"
WORK="$(mktemp -d /tmp/gcvla_inprocess_ab.XXXXXX)"
trap 'rm -rf "$WORK"' EXIT INT TERM
. "$ROOT/tests/bench/bench_run.sh"

commit_of() {  # the checkout a build dir was configured from
  local source
  source="$(sed -n 's/^CMAKE_HOME_DIRECTORY:INTERNAL=//p' "$1/CMakeCache.txt")"
  git -C "$source" rev-parse --short HEAD
}

runs=()
header="$(run_header)"
for config in $CONFIGS; do
  for round in $(seq "$ROUNDS"); do
    for side in before after; do
      build="$BEFORE"; [ "$side" = after ] && build="$AFTER"
      echo "inprocess_ab: $config round $round $side" >&2
      "$build/tests/bench/inprocess_bench" --config "$config" \
        --precisions fp32,bf16 --batch_sizes 1,16 --min_time_s 2 \
        >"$WORK/$config-$round-$side.json" 2>/dev/null
      runs+=("$config" "$round" "$side" "$WORK/$config-$round-$side.json")
    done
  done
done
/usr/bin/python3 - "$OUT" "$header" "$(commit_of "$BEFORE")" \
  "$(commit_of "$AFTER")" "${runs[@]}" <<'EOF'
import json, sys
out = {"run": json.loads(sys.argv[2]),
       "before_commit": sys.argv[3], "after_commit": sys.argv[4],
       "rounds": []}
out["run"]["command"] = ("tests/bench/inprocess_ab.sh (inprocess_bench "
                         "--precisions fp32,bf16 --batch_sizes 1,16 "
                         "--min_time_s 2, the two builds alternated)")
args = sys.argv[5:]
for i in range(0, len(args), 4):
    config, rnd, side, path = args[i:i + 4]
    rows = json.load(open(path))["results"]
    out["rounds"].append({
        "config": config, "round": int(rnd), "build": side,
        "cpu_us_per_request": {f"{r['precision']}@{r['batch_size']}":
                               round(r["cpu_us_per_request"], 1)
                               for r in rows}})
json.dump(out, open(sys.argv[1], "w"), indent=1, sort_keys=True)
EOF
echo "inprocess_ab: wrote $OUT" >&2
