#!/usr/bin/env python3
"""Figures of an isoneedle study (called by `isoneedle study`; also runnable by hand):
   plot_study.py OUT_DIR  — reads OUT_DIR/summary.json and the per-method aggregate CSVs.
   <scenario>_errors.png: tip-target distance (mm), tip angle (rad), mean von Mises stress (Pa) vs time,
   mean and +-1 standard deviation over trials, one line per method (the paper's Fig. 6 and 8).
   timing.png: per-step time split MM / Inv / FE per scenario and method (the paper's Table I)."""
import csv
import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read_columns(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows] for k in rows[0].keys()} if rows else {}


def main(out_dir):
    summary = json.load(open(os.path.join(out_dir, "summary.json")))
    written = []
    for scenario in summary["scenarios"]:
        fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
        for method in scenario["methods"]:
            c = read_columns(os.path.join(out_dir, method["aggregate_csv"]))
            if not c:
                continue
            t = c["time_s"]
            for ax, key, label in zip(axes, ["distance_mm", "angle_rad", "mean_von_mises_Pa"],
                                      ["tip-target distance (mm)", "tip angle (rad)", "mean von Mises (Pa)"]):
                mean, std = c[key + "_mean"], c[key + "_std"]
                ax.plot(t, mean, label=method["method"])
                ax.fill_between(t, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)], alpha=0.2)
                ax.set_ylabel(label)
        axes[0].legend()
        axes[-1].set_xlabel("time (s)")
        fig.suptitle("%s (%d trials)" % (scenario["name"], summary["trials"]))
        fig.tight_layout()
        path = os.path.join(out_dir, scenario["name"] + "_errors.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    labels, mm, inv, fe = [], [], [], []
    for scenario in summary["scenarios"]:
        for method in scenario["methods"]:
            split = method["step_ms_p50"]
            labels.append("%s\n%s" % (scenario["name"], method["method"]))
            mm.append(split["MM"]), inv.append(split["Inv"]), fe.append(split["FE"])
    fig, ax = plt.subplots(figsize=(max(5, 1.3 * len(labels)), 4))
    ax.bar(labels, mm, label="MM (lines 1-4)")
    ax.bar(labels, inv, bottom=mm, label="Inv (lines 6-12)")
    ax.bar(labels, fe, bottom=[a + b for a, b in zip(mm, inv)], label="FE (lines 15-17)")
    ax.set_ylabel("ms per step (p50)")
    ax.legend()
    fig.tight_layout()
    path = os.path.join(out_dir, "timing.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    print("\n".join(written))


if __name__ == "__main__":
    main(sys.argv[1])
