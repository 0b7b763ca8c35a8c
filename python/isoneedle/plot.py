"""Figures of an isoneedle study: `python3 -m isoneedle.plot OUT_DIR` (`isoneedle study` runs it).
   Reads OUT_DIR/summary.json and the per-method aggregate CSVs; needs matplotlib only (no part of
   the compiled extension).
   <scenario>_errors.png: tip-target distance (mm), tip angle (rad), mean von Mises stress (Pa) vs time
   (and the net stress, Pa, when the scenario has output.net_stress),
       mean and +-1 standard deviation over trials, one line per method (the paper's Fig. 6 and 8);
       the shaded band is the data-collection window (organ entry, or alignment, to arrival).
   end_errors.png: end-of-insertion tip-target distance and window-mean distance per mesh size
       (liver vertex count) and method, mean +- std over trials (the paper's Fig. 7).
   timing.png + timing.csv: per-step time at the end of insertion (p50 over the last steps), split
       MM (Algorithm 1 lines 1-4) / Inv (6-12) / FE (15-17), per scenario and method, as a stacked bar
       chart and a table with the iso/virtual ratio per phase (the paper's Table I)."""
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


def errors_figure(out_dir, summary, scenario):
    columns = [read_columns(os.path.join(out_dir, m["aggregate_csv"])) for m in scenario["methods"]]
    # With output.net_stress every method's CSV has the net stress: a fourth panel.
    net = all("mean_von_mises_net_Pa_mean" in c for c in columns if c)
    keys = ["distance_mm", "angle_rad", "mean_von_mises_Pa"] + (["mean_von_mises_net_Pa"] if net else [])
    labels = ["tip-target distance (mm)", "tip angle (rad)", "mean von Mises (Pa)"] + (
        ["net von Mises (Pa)"] if net else [])
    fig, axes = plt.subplots(len(keys), 1, figsize=(7, 2.7 * len(keys)), sharex=True)
    for method, c in zip(scenario["methods"], columns):
        if not c:
            continue
        t = c["time_s"]
        for ax, key, label in zip(axes, keys, labels):
            mean, std = c[key + "_mean"], c[key + "_std"]
            ax.plot(t, mean, label=method["method"])
            ax.fill_between(t, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)], alpha=0.2)
            ax.set_ylabel(label)
    first = scenario["methods"][0]
    if "window_start_s" in first:
        for ax in axes:
            ax.axvspan(first["window_start_s"]["mean"], first["window_end_s"]["mean"], color="0.9", zorder=-1)
    axes[0].legend()
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("%s (%d trials)" % (scenario["name"], summary["trials"]))
    fig.tight_layout()
    path = os.path.join(out_dir, scenario["name"] + "_errors.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def end_errors_figure(out_dir, summary):
    """Fig. 7: one point per scenario (mesh size) and method."""
    by_method = {}
    for scenario in summary["scenarios"]:
        for method in scenario["methods"]:
            by_method.setdefault(method["method"], []).append((scenario.get("vertices", 0), method))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name, points in sorted(by_method.items()):
        points.sort(key=lambda p: p[0])
        x = [p[0] for p in points]
        for ax, key in zip(axes, ["final_distance_mm", "window_mean_distance_mm"]):
            y = [p[1][key]["mean"] for p in points]
            e = [p[1][key]["std"] for p in points]
            ax.errorbar(x, y, yerr=e, marker="o", capsize=4, label=name)
    axes[0].set_ylabel("end-of-insertion tip-target distance (mm)")
    axes[1].set_ylabel("mean distance in the window (mm)")
    for ax in axes:
        ax.ticklabel_format(useOffset=False)
        ax.set_xlabel("tissue vertices")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("end-of-insertion errors per mesh size (%d trials)" % summary["trials"])
    fig.tight_layout()
    path = os.path.join(out_dir, "end_errors.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def timing_outputs(out_dir, summary):
    labels, mm, inv, fe, rows = [], [], [], [], []
    for scenario in summary["scenarios"]:
        per_method = {}
        for method in scenario["methods"]:
            split = method.get("step_ms_end_p50", method["step_ms_p50"])
            per_method[method["method"]] = split
            labels.append("%s\n%s" % (scenario["name"], method["method"]))
            mm.append(split["MM"]), inv.append(split["Inv"]), fe.append(split["FE"])
        for name, split in per_method.items():
            row = {"scenario": scenario["name"], "vertices": scenario.get("vertices", 0), "method": name,
                   "MM_ms": split["MM"], "Inv_ms": split["Inv"], "FE_ms": split["FE"],
                   "total_ms": split.get("total", split["MM"] + split["Inv"] + split["FE"]),
                   "constraints": split.get("constraints", "")}
            if name != "virtual" and "virtual" in per_method:
                v = per_method["virtual"]
                for key in ["MM", "Inv", "FE"]:
                    row[key + "_ratio_to_virtual"] = split[key] / v[key] if v[key] > 0 else ""
            rows.append(row)
    keys = ["scenario", "vertices", "method", "MM_ms", "Inv_ms", "FE_ms", "total_ms", "constraints",
            "MM_ratio_to_virtual", "Inv_ratio_to_virtual", "FE_ratio_to_virtual"]
    with open(os.path.join(out_dir, "timing.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    fig, ax = plt.subplots(figsize=(max(5, 1.3 * len(labels)), 4.5))
    ax.bar(labels, mm, label="MM (lines 1-4)")
    ax.bar(labels, inv, bottom=mm, label="Inv (lines 6-12)")
    ax.bar(labels, fe, bottom=[a + b for a, b in zip(mm, inv)], label="FE (lines 15-17)")
    ax.set_ylabel("ms per step at the end of insertion (p50)")
    ax.tick_params(axis="x", labelsize=7)
    ax.legend()
    fig.tight_layout()
    path = os.path.join(out_dir, "timing.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path, os.path.join(out_dir, "timing.csv")]


def main(out_dir):
    summary = json.load(open(os.path.join(out_dir, "summary.json")))
    written = [errors_figure(out_dir, summary, s) for s in summary["scenarios"]]
    written.append(end_errors_figure(out_dir, summary))
    written += timing_outputs(out_dir, summary)
    print("\n".join(written))


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1].startswith("-"):
        print("usage: python3 -m isoneedle.plot OUT_DIR  (a study's output folder)", file=sys.stderr)
        sys.exit(2)
    main(sys.argv[1])
