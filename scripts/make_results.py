#!/usr/bin/env python3
"""Writes docs/RESULTS.md from the output folders of `isoneedle study` (the paper's experiments).

   make_results.py --curve DIR --liver DIR --timing DIR [--timing DIR ...] [--notes FILE] [--out docs/RESULTS.md]

Each DIR is a study output folder (several --timing folders are merged into one table; the liver
study's own step times are not used there: it runs several trials at once, which skews them) (summary.json, aggregate CSVs, figures). If DIR/command.txt exists
(scripts/run_experiments.sh writes it) its content is quoted as the command that made the folder.
Figures are copied to docs/results/<experiment>_<figure>.png. The paper's numbers are those of
docs/design.md §8 (the paper's Fig. 6-8 and Table I). Every number of ours comes from the folders;
the optional notes file (why a target is missed, measured) is included verbatim at the end."""
import argparse
import datetime
import json
import os
import platform
import shutil
import subprocess

PAPER_CURVE = {"iso": {"final": 0.5, "angle": "0.08-0.13", "stress": 0.6e6},
               "virtual": {"final": 2.0, "angle": "0.18", "stress": 1.0e6}}
PAPER_LIVER = {"iso": 1.0, "virtual": 2.25}
PAPER_TIMING = {500: (4.88, 5.57), 1000: (9.09, 10.64), 2000: (21.07, 24.43)}


def load(folder):
    if not folder:
        return None, ""
    summary = json.load(open(os.path.join(folder, "summary.json")))
    command_file = os.path.join(folder, "command.txt")
    command = open(command_file).read().strip() if os.path.exists(command_file) else "(not recorded)"
    return summary, command


def machine():
    cpu = "unknown CPU"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = os.cpu_count()
    try:
        load_avg = "%.1f" % os.getloadavg()[0]
    except OSError:
        load_avg = "?"
    return "%s, %s logical cores (shared VM, load %s when the generator ran), %s %s" % (
        cpu, cores, load_avg, platform.system(), platform.release())


def git_revision(root):
    try:
        return subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def copy_figures(summary, folder, prefix, figures_dir):
    names = []
    for fig in summary.get("figures", []):
        src = os.path.join(folder, fig)
        if os.path.exists(src):
            dst = "%s_%s" % (prefix, fig)
            shutil.copyfile(src, os.path.join(figures_dir, dst))
            names.append(dst)
    return names


def saturation(folder, scenario, method, h=0.02, v_max=0.05, w_max=0.2):
    """Fractions of the window's steps whose command hit the EE angular / linear rate limit (measured from
    runs/<scenario>/<method>/trial_*/steps.csv; limits of the shipped scenarios: 50 mm/s, 0.2 rad/s)."""
    import csv
    ang = lin = total = 0
    for k, trial in enumerate(method.get("per_trial", [])):
        path = os.path.join(folder, "runs", scenario["name"], method["method"], "trial_%d" % trial["trial"], "steps.csv")
        if not os.path.exists(path):
            continue
        t0, t1 = trial["window_s"]
        for r in csv.DictReader(open(path)):
            if not (t0 - 1e-9 <= float(r["time_s"]) <= t1 + 1e-9):
                continue
            total += 1
            rot = sum(float(r[c]) ** 2 for c in ("command_rx_rad", "command_ry_rad", "command_rz_rad")) ** 0.5
            tra = sum(float(r[c]) ** 2 for c in ("command_dx_m", "command_dy_m", "command_dz_m")) ** 0.5
            ang += rot >= 0.999 * w_max * h
            lin += tra >= 0.999 * v_max * h
    return (ang / total, lin / total) if total else (float("nan"), float("nan"))


def methods_of(scenario):
    return {m["method"]: m for m in scenario["methods"]}


def verdict(ok):
    return "met" if ok else "**missed**"


def curve_section(summary, command, figures, folder):
    out = ["## Experiment 1: curved trajectory in the gel block (paper Fig. 5-6)", "",
           "Command (%d trial(s); the gel has no respiration, so trials are identical):" % summary["trials"], "",
           "```", command, "```", ""]
    scenario = summary["scenarios"][0]
    ms = methods_of(scenario)
    first = scenario["methods"][0]
    out += ["Window (data collection, paper section IV: 'from alignment to arrival'): from %.2f s (the tip enters the "
            "gel, or is within %.1f mm of the target) to the arrival of the target at the end of the path (%.2f s); "
            "'final' is the last step of the run (%d steps)." % (first["window_start_s"]["mean"], summary.get("alignment_mm", 1.0),
                                                    scenario.get("arrival_s") or 0, first["steps"]), "",
            "| method | final tip error (mm) | paper | mean error in window (mm) | final angle (rad) | paper | "
            "final mean von Mises (Pa) | stress / virtual | paper | steps at the angular / linear rate limit |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    virtual_stress = ms["virtual"]["final_mean_von_mises_Pa"]["mean"] if "virtual" in ms else None
    for name, m in ms.items():
        p = PAPER_CURVE.get(name, {})
        stress = m["final_mean_von_mises_Pa"]["mean"]
        ratio = "%.2f" % (stress / virtual_stress) if virtual_stress else "-"
        sa, sl = saturation(folder, scenario, m)
        out.append("| %s | %.3f | %s | %.3f | %.4f | %s | %.1f | %s | %s | %.0f %% / %.0f %% |" % (
            name, m["final_distance_mm"]["mean"], p.get("final", "-"), m["window_mean_distance_mm"]["mean"],
            m["final_angle_rad"]["mean"], p.get("angle", "-"), stress, ratio,
            "%.1f MPa" % (p["stress"] / 1e6) if "stress" in p else "-", 100 * sa, 100 * sl))
    out.append("")
    if "iso" in ms:
        iso = ms["iso"]
        out += ["Targets (issue 7):", "",
                "- final tip error <= 0.5 mm with iso: %.3f mm, %s" % (
                    iso["final_distance_mm"]["mean"], verdict(iso["final_distance_mm"]["mean"] <= 0.5)),
                "- angle error <= 0.08 rad with iso: %.4f rad, %s" % (
                    iso["final_angle_rad"]["mean"], verdict(iso["final_angle_rad"]["mean"] <= 0.08))]
        if virtual_stress:
            r = iso["final_mean_von_mises_Pa"]["mean"] / virtual_stress
            out.append("- end stress of iso <= 0.6 x virtual: %.2f x, %s" % (r, verdict(r <= 0.6)))
        out.append("")
    for f in figures:
        out += ["![%s](results/%s)" % (f, f), ""]
    return out


def liver_section(summary, command, figures, folder):
    out = ["## Experiment 2: liver under the skin with respiration (paper Fig. 7-8)", "",
           "Command (%d trial(s) per mesh size and method, trial k at respiration phase 2 pi k / %d):" % (
               summary["trials"], summary["trials"]), "", "```", command, "```", "",
           "Window: from the puncture of the liver capsule (before it the tip is held in the skin, 10 mm above the "
           "liver, and cannot follow a target that respiration moves sideways) to the arrival of the target at the "
           "tumour; 'end of insertion' is the last step.", "",
           "| scenario | liver vertices | method | mean distance in window (mm), mean +- std over trials | paper | "
           "end-of-insertion distance (mm) | final angle (rad) | steps | steps at the angular / linear rate limit |",
           "|---|---|---|---|---|---|---|---|---|"]
    iso_ok, iso_below_virtual = True, True
    for scenario in sorted(summary["scenarios"], key=lambda s: s.get("vertices", 0)):
        ms = methods_of(scenario)
        for name, m in ms.items():
            w = m["window_mean_distance_mm"]
            sa, sl = saturation(folder, scenario, m)
            out.append("| %s | %d | %s | %.3f +- %.3f | %s | %.3f +- %.3f | %.4f | %d | %.0f %% / %.0f %% |" % (
                scenario["name"], scenario.get("vertices", 0), name, w["mean"], w["std"], PAPER_LIVER.get(name, "-"),
                m["final_distance_mm"]["mean"], m["final_distance_mm"]["std"], m["final_angle_rad"]["mean"], m["steps"],
                100 * sa, 100 * sl))
        if "iso" in ms:
            iso_ok &= ms["iso"]["window_mean_distance_mm"]["mean"] <= 1.0
            if "virtual" in ms:
                # "lower" means by more than 1 %: micrometre differences are not a result
                iso_below_virtual &= (ms["iso"]["window_mean_distance_mm"]["mean"]
                                      < 0.99 * ms["virtual"]["window_mean_distance_mm"]["mean"])
    out += ["", "Targets (issue 7):", "",
            "- mean distance error <= 1.0 mm with iso at every mesh size: %s" % verdict(iso_ok),
            "- iso lower than virtual (by more than 1 %%) at every mesh size: %s" % verdict(iso_below_virtual), ""]
    for f in figures:
        out += ["![%s](results/%s)" % (f, f), ""]
    return out


def timing_section(summary, command, figures):
    out = ["## Experiment 3: step time at the end of insertion (paper Table I)", "",
           "Command:", "", "```", command, "```", "",
           "p50 over the last %d steps of each run (the end of insertion: most constraint rows). MM = Algorithm 1 "
           "lines 1-4 (free motion with assembly and CHOLMOD refactorization, rows, W and W_O), Inv = lines 6-12 "
           "(the 12 perturbations), FE = lines 15-17 (final solve and correction). Backend: %s." % (
               summary.get("end_steps", 25), summary.get("backend", "cpu")), "",
           "| scenario | vertices | method | rows | MM (ms) | Inv (ms) | FE (ms) | total (ms) | iso/virtual MM, Inv, FE | "
           "paper total (ms) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for scenario in sorted(summary["scenarios"], key=lambda s: s.get("vertices", 0)):
        ms = methods_of(scenario)
        paper = None
        for n, p in PAPER_TIMING.items():
            if abs(scenario.get("vertices", 0) - n) <= 0.1 * n:
                paper = p
        for name, m in ms.items():
            t = m["step_ms_end_p50"]
            ratio = "-"
            if name != "virtual" and "virtual" in ms:
                v = ms["virtual"]["step_ms_end_p50"]
                ratio = ", ".join("%.2f" % (t[k] / v[k]) if v[k] > 0 else "-" for k in ("MM", "Inv", "FE"))
            paper_total = "-"
            if paper:
                paper_total = "%.2f" % (paper[0] if name == "iso" else paper[1]) if name in ("iso", "virtual") else "-"
            out.append("| %s | %d | %s | %.0f | %.2f | %.3f | %.3f | %.2f | %s | %s |" % (
                scenario["name"], scenario.get("vertices", 0), name, t["constraints"], t["MM"], t["Inv"], t["FE"],
                t["total"], ratio, paper_total))
    out += ["", "The paper's times are on a Ryzen 9 5900X + RTX 3070 Ti with its GPU compliance; ours above are "
            "CPU-only on the machine stated at the top.", ""]
    for f in figures:
        out += ["![%s](results/%s)" % (f, f), ""]
    return out


def device_timing_section(folders, device):
    """Experiment 3 on the GPU machine: the same study run once per backend (cpu, vulkan) there."""
    runs = []
    for folder in folders:
        summary, command = load(folder)
        runs.append((summary.get("backend", "?"), summary, command))
    out = ["## Experiment 3 on the GPU machine: CPU and Vulkan backends (paper Table I)", "",
           "Machine: %s. Commands (one per backend, same machine, one after the other):" % device, "", "```"]
    out += [c for _, _, c in runs] + ["```", "",
                                      "p50 over the last steps of each run, ms; MM includes W and W_O (the part the "
                                      "GPU computes), so backend/cpu compares MM and the total.", "",
                                      "| scenario | vertices | method | backend | rows | MM (ms) | Inv (ms) | FE (ms) | "
                                      "total (ms) | total / cpu total | paper total (ms) |",
                                      "|---|---|---|---|---|---|---|---|---|---|---|"]
    cpu_total = {}
    for backend, summary, _ in runs:
        if backend == "cpu":
            for sc in summary["scenarios"]:
                for name, m in methods_of(sc).items():
                    cpu_total[(sc["name"], name)] = m["step_ms_end_p50"]["total"]
    for backend, summary, _ in sorted(runs, key=lambda r: r[0] != "cpu"):
        for sc in sorted(summary["scenarios"], key=lambda s: s.get("vertices", 0)):
            paper = None
            for n, p in PAPER_TIMING.items():
                if abs(sc.get("vertices", 0) - n) <= 0.1 * n:
                    paper = p
            for name, m in methods_of(sc).items():
                t = m["step_ms_end_p50"]
                ref = cpu_total.get((sc["name"], name))
                ratio = "%.2f" % (t["total"] / ref) if ref else "-"
                paper_total = "%.2f" % (paper[0] if name == "iso" else paper[1]) if paper and name in ("iso", "virtual") else "-"
                out.append("| %s | %d | %s | %s | %.0f | %.2f | %.3f | %.3f | %.2f | %s | %s |" % (
                    sc["name"], sc.get("vertices", 0), name, backend, t["constraints"], t["MM"], t["Inv"], t["FE"],
                    t["total"], ratio, paper_total))
    return out + [""]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--curve")
    ap.add_argument("--liver")
    ap.add_argument("--timing", action="append", default=[])
    ap.add_argument("--device-timing", action="append", default=[],
                    help="a timing study folder run on the GPU machine (one per backend)")
    ap.add_argument("--device", default="the GPU machine", help="its name and card, for the device section")
    ap.add_argument("--notes")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "docs", "RESULTS.md"))
    args = ap.parse_args()
    out_path = os.path.abspath(args.out)
    figures_dir = os.path.join(os.path.dirname(out_path), "results")
    os.makedirs(figures_dir, exist_ok=True)
    root = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
    lines = ["# Results: the paper's experiments", "",
             "Generated by `scripts/make_results.py` on %s from the study folders below (revision %s); "
             "do not edit by hand, re-run the commands instead." % (
                 datetime.datetime.now().strftime("%Y-%m-%d %H:%M"), git_revision(root)), "",
             "- Machine: %s." % machine(),
             "- Backend: CPU reference (CHOLMOD, fp64) on this machine; %s" % (
                 "the GPU machine's CPU and Vulkan runs are in the last table." if args.device_timing else
                 "no GPU numbers here (they come from the GPU machine: `--device-timing`)."),
             "- Paper's numbers: docs/design.md §8 (the paper's Fig. 6-8, Table I).",
             "- All three experiments and this page in one command: `scripts/run_experiments.sh BINARY OUT TRIALS` "
             "(the runs below were launched one by one with the commands shown, in parallel with other work).", ""]
    for key, section in [("curve", curve_section), ("liver", liver_section)]:
        folder = getattr(args, key)
        summary, command = load(folder)
        if summary is None:
            continue
        figures = copy_figures(summary, folder, key, figures_dir)
        lines += section(summary, command, figures, folder)
    timing_folders = args.timing
    if timing_folders:
        merged, commands, figures = None, [], []
        for k, folder in enumerate(timing_folders):
            summary, command = load(folder)
            commands.append(command)
            if merged is None:
                merged = dict(summary, scenarios=[])
            merged["scenarios"] += summary["scenarios"]
            if folder in args.timing:
                figures += copy_figures({"figures": ["timing.png"]}, folder, "timing%d" % k, figures_dir)
        lines += timing_section(merged, "\n".join(commands), figures)
    if args.device_timing:
        lines += device_timing_section(args.device_timing, args.device)
    if args.notes:
        lines += [open(args.notes).read().rstrip(), ""]
    with open(out_path, "w") as f:
        f.write("\n".join(lines))
    print(out_path)


if __name__ == "__main__":
    main()
