#!/usr/bin/env bash
# Issue #16 item 5 and #30, the measured result: random weights vs a
# trained base vs the base with a Stage-4 GCRF, on the protocol
# (docs/EVAL.md, "Trained policies"), in either world.
#   sim/closed_loop_result.sh BASE_PACKAGE OUT_DIR
#     (BUILD_DIR, WORLD=kinematic|mujoco, COLLECT_SEED=3000,
#      COLLECT_STATES=100, COLLECT_TASKS=all, SIGMA=0.3, STATES=50,
#      TASKS=all, BASELINES="random base": the protocol runs besides the
#      Stage-4 package's, any of the two or none; STAGE4_ABLATIONS=
#      router,forced_on: the Stage-4 package's columns)
# 1. Stage-4 collection on a cohort of its own (seed 3000: neither the
#    protocol's 1000 nor the demonstrations' 2000), as the paper has it:
#    the base served with --rollout_log_dir and --rollout_sigma runs every
#    collection state twice, once as a base-policy rollout (GCRF off,
#    b = 0: its outcome trains Q(c, 0) and the router's "no intervention"
#    side) and once as an intervention rollout (GCRF forced on, the
#    residual latent sampled as mu + sigma eps), each episode's outcome
#    reported; the two rollouts of a state carry the episode-id tags
#    /base and /intervention.
# 2. gcvla_ref.stage4 trains the router, residual and value head from that
#    log and writes OUT_DIR/stage4 (verified by gcvla-model).
# 3. The protocol (seed 1000) against the embedded random-weights tiny
#    (GCRF off and router), the base (GCRF off) and the Stage-4 package
#    (router and forced on), one server each, the same episode ids.
# 4. OUT_DIR/summary.json: what docs/EVAL.md quotes that the results files
#    of step 3 do not hold (the collection's successes and wall time, Stage
#    4's held-out value accuracy and wall time, how often the Stage-4
#    router fired); commit it with random.json, base.json and stage4.json
#    (docs/eval/trained_*.json).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
B="${BUILD_DIR:-$ROOT/build}"
PKG="${1:?usage: closed_loop_result.sh BASE_PACKAGE OUT_DIR}"
OUT="${2:?usage: closed_loop_result.sh BASE_PACKAGE OUT_DIR}"
WORLD=${WORLD:-kinematic}
COLLECT_SEED=${COLLECT_SEED:-3000}; COLLECT_STATES=${COLLECT_STATES:-100}
COLLECT_TASKS=${COLLECT_TASKS:-}
SIGMA=${SIGMA:-0.3}
STATES=${STATES:-50}; TASKS=${TASKS:-}; BASELINES=${BASELINES-random base}
STAGE4_ABLATIONS=${STAGE4_ABLATIONS:-router,forced_on}
export PYTHONPATH="$ROOT/client/python:$ROOT/sim:$ROOT/models/python:$B/sim/mujoco"
mkdir -p "$OUT"
PID=""
trap '[ -n "$PID" ] && kill "$PID" 2>/dev/null; true' EXIT

port() { /usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
# serve NAME FLAGS...: a server on a free port, log OUT/NAME.server.log;
# returns once it answers GetModelInfo.
serve() {
  local name=$1; shift
  PORT=$(port)
  "$B/server/gcvla_server" --listen "127.0.0.1:$PORT" --metrics_address= \
    --intra_op_threads 1 --grace_period_s 1 "$@" \
    >"$OUT/$name.server.log" 2>&1 &
  PID=$!
  /usr/bin/python3 - "$PORT" <<'EOF'
import sys, time
from gcvla_client import PolicyClient
deadline = time.monotonic() + 120
while True:
    try:
        with PolicyClient(f"127.0.0.1:{sys.argv[1]}", timeout=5) as c:
            c.model_info()
        break
    except Exception:
        if time.monotonic() > deadline:
            raise
        time.sleep(0.5)
EOF
}
stop() { kill "$PID"; wait "$PID" || true; PID=""; }
# ev [--tasks T] FLAGS...: the eval runner against the server on PORT; the
# first --tasks given wins over TASKS.
ev() {
  local tasks=()
  [ -n "$TASKS" ] && tasks=(--tasks "$TASKS")
  if [ "${1:-}" = --tasks ]; then
    tasks=(); [ -n "$2" ] && tasks=(--tasks "$2")
    shift 2
  fi
  /usr/bin/python3 -m gcvla_sim.eval --address "127.0.0.1:$PORT" --quiet \
    --world "$WORLD" "${tasks[@]}" "$@"
}

echo "== 1. Stage-4 collection ($WORLD world): seed $COLLECT_SEED, $COLLECT_STATES states per task (${COLLECT_TASKS:-${TASKS:-all tasks}}), base-policy and intervention rollouts, sigma $SIGMA"
rm -rf "$OUT/rollouts"
serve collect --model_dir "$PKG" --rollout_log_dir "$OUT/rollouts" \
  --rollout_sigma "$SIGMA"
ev --tasks "${COLLECT_TASKS:-$TASKS}" --seed "$COLLECT_SEED" \
  --initial_states "$COLLECT_STATES" --ablations off --episode_id_tag base \
  --report_outcomes --out "$OUT/collect_base.json"
ev --tasks "${COLLECT_TASKS:-$TASKS}" --seed "$COLLECT_SEED" \
  --initial_states "$COLLECT_STATES" --ablations forced_on \
  --episode_id_tag intervention --report_outcomes \
  --out "$OUT/collect_intervention.json"
stop

echo "== 2. Stage 4"
rm -rf "$OUT/stage4"
STAGE4_START=$SECONDS
/usr/bin/python3 -m gcvla_ref.stage4 --package "$PKG" \
  --rollouts "$OUT/rollouts" --out "$OUT/stage4" --seed 0 --threads 2
"$B/models/gcvla-model" verify "$OUT/stage4"
STAGE4_S=$((SECONDS - STAGE4_START))

echo "== 3. The protocol: seed 1000, $STATES states per task"
if [[ " $BASELINES " == *" random "* ]]; then
  serve random
  # The embedded tiny's random weights (its config has no gcrf.trained: the
  # router column is the random GCRF's).
  ev --initial_states "$STATES" --ablations off,router --markdown \
    --out "$OUT/random.json"
  stop
fi
if [[ " $BASELINES " == *" base "* ]]; then
  # The base alone is GCRF off. The Stage-4 package has the base's weights
  # outside the GCRF, so its `off` column would repeat this one.
  serve base --model_dir "$PKG"
  ev --initial_states "$STATES" --ablations off --markdown \
    --out "$OUT/base.json"
  stop
fi
# Its log (sigma 0: nothing sampled, answers unchanged) says per replan
# whether the GCRF acted and which latent selection chose.
rm -rf "$OUT/stage4_eval_log"
serve stage4 --model_dir "$OUT/stage4" --rollout_log_dir "$OUT/stage4_eval_log"
ev --initial_states "$STATES" --ablations "$STAGE4_ABLATIONS" --markdown \
  --out "$OUT/stage4.json"
stop
/usr/bin/python3 -m gcvla_sim.gcrf_rates "$OUT/stage4_eval_log" \
  --out "$OUT/gcrf_rates.json"
# Paired, by initial state: Stage 4 (router, forced on) against the base.
if [ -f "$OUT/base.json" ]; then
  for col in ${STAGE4_ABLATIONS//,/ }; do
    /usr/bin/python3 -m gcvla_sim.compare "$OUT/base.json:off" \
      "$OUT/stage4.json:$col" --out "$OUT/paired_$col.json"
  done
fi
echo "== 4. Summary: $OUT/summary.json"
/usr/bin/python3 - "$OUT" "$STAGE4_S" <<'EOF'
import json, os, sys
out, stage4_s = sys.argv[1], int(sys.argv[2])


def load(name):
    with open(os.path.join(out, name), encoding="utf-8") as f:
        return json.load(f)


def collection(name):
    c = load(name)
    cells = [(t, cell) for t in c["table"]["tasks"]
             for cell in t["cells"].values()]
    return {"seed": c["protocol"]["initial_state_seed"],
            "initial_states": c["protocol"]["initial_states"],
            "wall_s": c["timings"]["wall_s"],
            "episodes": c["timings"]["episodes"],
            "successes": sum(cell["successes"] for _, cell in cells),
            "per_task": {f"{t['suite']}/{t['task']}":
                         [cell["successes"], cell["episodes"]]
                         for t, cell in cells}}


report = load("stage4/stage4_report.json")
summary = {
    "collect_base": collection("collect_base.json"),
    "collect_intervention": collection("collect_intervention.json"),
    "stage4": {"wall_s_with_verify": stage4_s,
               "package": report["package"], "counts": report["counts"],
               "heldout_before": report["heldout_before"],
               "heldout_after": report["heldout_after"]},
    "stage4_eval_log": load("gcrf_rates.json"),
}
with open(os.path.join(out, "summary.json"), "w", encoding="utf-8") as f:
    json.dump(summary, f, indent=1)
    f.write("\n")
EOF
