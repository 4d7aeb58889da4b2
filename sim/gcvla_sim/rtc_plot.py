"""The real-time chunking evaluation as lines over the delay d: success
with its Wilson interval (the trained package) and the jump at chunk
switches (every file given), one line per execution mode; the paused
synchronous reference is a flat line. Needs matplotlib.

    python3 -m gcvla_sim.rtc_plot docs/eval/rtc_reach.json \\
        docs/eval/rtc_random.json --out docs/eval_rtc.png
"""

import argparse
import json
import sys


def _series(results, key):
    """{mode: ([d], [value], [(low, high)] or None)} from a file's cells."""
    delays = results["protocol"]["delays"]
    out = {}
    for c in results["cells"]:
        out.setdefault(c["mode"], []).append(c)
    series = {}
    for mode, cells in out.items():
        if cells[0]["paused"]:
            cells = cells * len(delays)
            ds = delays
        else:
            ds = [c["delay_steps"] for c in cells]
        values = [c[key] if c[key] is not None else float("nan")
                  for c in cells]
        ci = [tuple(c["ci95"]) for c in cells] if key == "rate" else None
        series[mode] = (ds, values, ci)
    return series


def plot(results_list, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    panels = [(results_list[0], "rate", "success (95 % Wilson)")]
    panels += [(r, "switch_jump_mean", "jump at switches (m/tick)")
               for r in results_list]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.8))
    for ax, (results, key, label) in zip(axes, panels):
        for mode, (ds, values, ci) in _series(results, key).items():
            line, = ax.plot(ds, values, marker="o", label=mode,
                            linestyle="--" if mode == "sync" else "-")
            if ci:
                ax.fill_between(ds, [lo for lo, _ in ci],
                                [hi for _, hi in ci], alpha=0.12,
                                color=line.get_color())
        ax.set_xlabel("inference delay d (control steps)")
        ax.set_ylabel(label)
        ax.set_xticks(results["protocol"]["delays"])
        name = results["model"]["config_name"]
        ax.set_title(f"{name} (random weights)"
                     if results.get("package") == "default" else name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", nargs="+", help="gcvla_sim.rtc_eval JSON")
    p.add_argument("--out", required=True, help=".png or .svg")
    args = p.parse_args(argv)
    results = []
    for path in args.results:
        with open(path) as f:
            results.append(json.load(f))
    plot(results, args.out)
    print(f"plot: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
