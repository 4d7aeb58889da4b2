"""How a served package's GCRF acted, from the server's rollout log of a
protocol run (--rollout_log_dir with sigma 0: answers unchanged): per GCRF
mode, replans, router firing rate, how often the GCRF was applied and how
often selection kept mu; the router probability's and Q(c, mu) - Q(c, 0)'s
1st / 50th / 99th percentiles; the firing rate per task family (from the
episode ids gcvla-eval gives).

    python3 -m gcvla_sim.gcrf_rates LOGDIR [--out rates.json]
"""

import argparse
import collections
import glob
import json
import os
import sys

import numpy as np


def _family(episode_id):
    task = episode_id.split("/")[3]  # gcvla-sim/<seed>/<suite>/<task>/...
    for family in ("reach", "push", "put"):
        if task.startswith(family):
            return "pick_place" if family == "put" else family
    return "other"


def rates(log_dir):
    rows = collections.defaultdict(list)
    for shard in sorted(glob.glob(os.path.join(log_dir, "*.jsonl"))):
        with open(shard, encoding="utf-8") as f:
            for line in f:
                r = json.loads(line)
                if r["kind"] == "step":
                    rows[r["gcrf_mode"]].append(r)
    out = {}
    for mode, rs in sorted(rows.items()):
        n = len(rs)
        fires = sum(r["router_decision"] for r in rs)
        applied = [r for r in rs if r["intervened"]]
        mu = sum(r["mu_selected"] for r in applied)
        p = np.array([r["router_probability"] for r in rs])
        gap = np.array([r["q_mu"] - r["q_zero"] for r in rs])
        by_family = collections.defaultdict(lambda: [0, 0])
        for r in rs:
            f = by_family[_family(r["episode_id"])]
            f[0] += r["router_decision"]
            f[1] += 1
        out[mode] = {
            "replans": n, "router_fires": fires, "intervened": len(applied),
            "mu_selected_when_intervened": mu,
            "router_firing_rate": fires / n,
            "mu_selection_rate": mu / max(len(applied), 1),
            "router_probability_p1_p50_p99":
                [round(float(v), 4) for v in np.percentile(p, [1, 50, 99])],
            "q_mu_minus_q_zero_p1_p50_p99":
                [round(float(v), 4) for v in np.percentile(gap, [1, 50, 99])],
            "router_firing_rate_by_family": {
                k: v[0] / v[1] for k, v in sorted(by_family.items())}}
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("log_dir")
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    result = rates(args.log_dir)
    for mode, c in result.items():
        print(f"stage4 {mode}: {c['replans']} replans, router fires on "
              f"{c['router_firing_rate']:.1%}, GCRF applied on "
              f"{c['intervened'] / c['replans']:.1%}, selection takes mu on "
              f"{c['mu_selection_rate']:.1%} of those (else z = 0)")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
