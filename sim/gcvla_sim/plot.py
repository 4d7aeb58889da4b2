"""Bar chart of eval results: success per task (grouped by suite, then the
suite means and the mean over suites), one bar per column, with the 95 %
Wilson interval as an error bar. Needs matplotlib (Debian:
python3-matplotlib); the eval itself does not.

    python3 -m gcvla_sim.plot expert.json router.json --out docs/eval_sim.png
"""

import argparse
import json
import sys


def _columns(results_list):
    """-> [(label, {row label: cell})] over every file's ablations; labels
    get the policy's name when several files are merged."""
    out = []
    for res in results_list:
        table = res["table"]
        model = res.get("model", {})
        who = model.get("config_name", model.get("policy", ""))
        for col in table["columns"]:
            cells = {}
            for row in table["tasks"]:
                cells[f"{row['suite']}/{row['task']}"] = row["cells"][col]
            for row in table["suites"]:
                cells[f"{row['suite']} mean"] = row["cells"][col]
            cells["mean over suites"] = \
                table["mean_over_suites"]["cells"][col]
            label = col if len(results_list) == 1 or col == who else \
                f"{who}: {col}"
            out.append((label, cells))
    return out


def plot_results(results_list, path, title=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    columns = _columns(results_list)
    rows = list(columns[0][1])
    x = np.arange(len(rows))
    width = 0.8 / len(columns)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(rows) + 2), 4.2))
    for k, (label, cells) in enumerate(columns):
        rate = np.array([100 * cells[r]["rate"] if r in cells else np.nan
                         for r in rows])
        lo = np.array([100 * cells[r]["ci95"][0] if r in cells else np.nan
                       for r in rows])
        hi = np.array([100 * cells[r]["ci95"][1] if r in cells else np.nan
                       for r in rows])
        ax.bar(x + (k - (len(columns) - 1) / 2) * width, rate, width,
               yerr=[rate - lo, hi - rate], capsize=2, label=label)
    ax.set_xticks(x)
    ax.set_xticklabels(rows, rotation=30, ha="right", fontsize=8)
    ax.set_ylim(0, 119)
    ax.set_yticks(range(0, 101, 20))
    summaries = sum(1 for r in rows if r.endswith("mean") or
                    r == "mean over suites")
    ax.axvline(len(rows) - summaries - 0.5, color="gray", lw=0.8, ls=":")
    ax.set_ylabel("success % (95 % Wilson interval)")
    first = results_list[0]["protocol"]
    ax.set_title(title or
                 f"gcvla_sim: {first['initial_states']} fixed initial states "
                 f"per task (seed {first['initial_state_seed']})",
                 fontsize=10)
    ax.legend(fontsize=8, loc="upper center", ncol=min(len(columns), 6),
              frameon=False)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", nargs="+", help="results JSON files")
    p.add_argument("--out", required=True, help=".png or .svg")
    p.add_argument("--title", default=None)
    args = p.parse_args(argv)
    results = []
    for path in args.results:
        with open(path) as f:
            results.append(json.load(f))
    plot_results(results, args.out, args.title)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
