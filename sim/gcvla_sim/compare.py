"""Paired comparison of two columns from two results files (gcvla-eval
--out): the same protocol's episodes matched by (suite, task, initial
state), the paired counts (both won, only a, only b, neither), the
difference in success and the exact McNemar p-value, each column's rate
with its 95 % Wilson interval, and whether b's rate lies inside a's
interval; overall, per family and per task ("<suite>/<task>").

    python3 -m gcvla_sim.compare base.json:off stage4.json:router \\
        [--out paired.json]
"""

import argparse
import json
import sys

from . import stats


def _column(arg):
    path, _, ablation = arg.rpartition(":")
    if not path:
        raise ValueError(f"{arg!r}: expected FILE:ABLATION")
    with open(path, encoding="utf-8") as f:
        results = json.load(f)
    outcome = {(e["suite"], e["task"], e["initial_state"]):
               (e["family"], bool(e["success"]))
               for e in results["episodes"] if e["ablation"] == ablation}
    if not outcome:
        raise ValueError(f"{path} has no episode of ablation {ablation!r}")
    return results["protocol"]["initial_states_sha256"], outcome


def _rate(successes, n):
    low, high = stats.wilson_interval(successes, n)
    return {"successes": successes, "episodes": n,
            "rate": successes / n if n else 0.0, "ci95": [low, high]}


def compare(a_arg, b_arg):
    digest_a, a = _column(a_arg)
    digest_b, b = _column(b_arg)
    if digest_a != digest_b:
        raise ValueError(f"{a_arg} and {b_arg} evaluated different cohorts "
                         f"({digest_a} vs {digest_b})")
    keys = sorted(set(a) & set(b))
    out = {"a": a_arg, "b": b_arg, "initial_states_sha256": digest_a}
    groups = {"all": keys}
    for family in sorted({a[k][0] for k in keys}):
        groups[family] = [k for k in keys if a[k][0] == family]
    for suite, task in sorted({(k[0], k[1]) for k in keys}):
        groups[f"{suite}/{task}"] = [k for k in keys
                                     if (k[0], k[1]) == (suite, task)]
    for name, ks in groups.items():
        out[name] = _paired(a, b, ks)
    return out


def _paired(a, b, keys):
    """The paired account of episodes `keys` (see the module's comment)."""
    both = sum(a[k][1] and b[k][1] for k in keys)
    only_a = sum(a[k][1] and not b[k][1] for k in keys)
    only_b = sum(b[k][1] and not a[k][1] for k in keys)
    rate_a = _rate(sum(a[k][1] for k in keys), len(keys))
    rate_b = _rate(sum(b[k][1] for k in keys), len(keys))
    low, high = rate_a["ci95"]
    return {
        "pairs": len(keys), "both": both, "only_a": only_a, "only_b": only_b,
        "neither": len(keys) - both - only_a - only_b,
        "delta_pp": 100.0 * (only_b - only_a) / max(len(keys), 1),
        "mcnemar_exact_p": stats.mcnemar_exact_p(only_a, only_b),
        "a": rate_a, "b": rate_b,
        "b_inside_a_ci95": low <= rate_b["rate"] <= high}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", help="FILE:ABLATION, the baseline")
    p.add_argument("b", help="FILE:ABLATION")
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    try:
        result = compare(args.a, args.b)
    except ValueError as e:
        print(f"compare: {e}", file=sys.stderr)
        return 1
    for name, r in result.items():
        if isinstance(r, dict):
            print(f"{name}: {r['b']['successes']}/{r['pairs']} vs "
                  f"{r['a']['successes']}/{r['pairs']}, {r['delta_pp']:+.1f} "
                  f"pp ({r['both']} both, {r['only_a']} only a, "
                  f"{r['only_b']} only b, {r['neither']} neither; exact "
                  f"McNemar p = {r['mcnemar_exact_p']:.3g}; b inside a's "
                  f"95 % interval: {r['b_inside_a_ci95']})")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
