"""Sweep the gel's stiffness: how far the needle tip follows a sideways motion of the robot.

A notebook-style example of the Python API (cells marked `# %%` run one by one in Jupyter, VS Code
or Spyder; the whole file runs as a script):

    PYTHONPATH=build/python python3 examples/python/sweep_stiffness.py deflection.png

The scenario is scenarios/quickstart.jsonc (a gel block, a steel 18 G needle) with its Young's
modulus replaced, run after run, by Scenario.replace; nothing is written to disk but the figure.
The robot's motion is prescribed (open loop, control.method "none"): the needle goes in along its
axis at 7.5 mm/s and, from --lateral-start on (after the gel is punctured), the base also moves
sideways (+x) at 5 mm/s. Inside a soft gel the tip follows the base; a stiffer gel holds it, so its
lateral deflection is smaller. The figure plots the tip's lateral deflection (mm) against time for
each modulus, with the base's lateral motion for reference. --data writes the series as JSON.
"""
# %% Setup
import argparse
import json
import pathlib
import sys

import numpy as np

import isoneedle

REPOSITORY = pathlib.Path(__file__).resolve().parents[2]
INSERTION_SPEED = 0.0075  # m/s along the needle axis
LATERAL_SPEED = 0.005  # m/s along +x, from the lateral start on


def parse_arguments(argv):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("png", type=pathlib.Path, help="the figure to write (PNG)")
    parser.add_argument("--scenario", type=pathlib.Path, default=REPOSITORY / "scenarios" / "quickstart.jsonc")
    parser.add_argument("--moduli", type=float, nargs="+", default=[15e3, 30e3, 60e3],
                        help="the gel's Young's moduli, Pa (default: the quickstart's 15 kPa, 30 and 60 kPa)")
    parser.add_argument("--duration", type=float, default=2.0, help="simulated time of each run, s (default 2)")
    parser.add_argument("--lateral-start", type=float, default=1.0,
                        help="when the base starts moving sideways, s (default 1: the gel is punctured by then)")
    parser.add_argument("--data", type=pathlib.Path, help="also write the series as JSON")
    return parser.parse_args(argv)


# %% One run: a scenario with the gel's modulus replaced, stepped with a prescribed robot motion
def run(base, young_modulus, duration, lateral_start):
    """The series of one run: time (s), the tip's and the base's lateral (x) displacement (mm)."""
    scenario = base.replace({"tissues/0/material/young_modulus": young_modulus, "control/method": "none"},
                            duration=duration)
    sim = isoneedle.InsertionSimulation(scenario)
    h, axis = scenario.time_step, scenario.needle_direction
    start = sim.needle_positions()
    tip0, base0 = start[-1].copy(), start[0].copy()
    series = {"young_modulus": young_modulus, "time": [], "tip_x_mm": [], "base_x_mm": [], "punctured_at": None}
    for k in range(int(round(duration / h))):
        velocity = INSERTION_SPEED * axis
        if k * h >= lateral_start:
            velocity = velocity + np.array([LATERAL_SPEED, 0.0, 0.0])
        sim.command_end_effector(velocity * h, np.zeros(3))
        report = sim.step()
        if series["punctured_at"] is None and sim.tissue_punctured(0):
            series["punctured_at"] = report["time"]
        series["time"].append(report["time"])
        series["tip_x_mm"].append(1e3 * float(report["tip"][0] - tip0[0]))
        series["base_x_mm"].append(1e3 * float(sim.needle_positions()[0][0] - base0[0]))
    return series


# %% The sweep
def sweep(scenario_file, moduli, duration, lateral_start):
    base = isoneedle.load_scenario(scenario_file)
    runs = []
    for young_modulus in moduli:
        series = run(base, young_modulus, duration, lateral_start)
        runs.append(series)
        punctured = "not punctured" if series["punctured_at"] is None else f"punctured at {series['punctured_at']:.2f} s"
        print(f"E = {young_modulus / 1e3:5.1f} kPa: gel {punctured}, tip deflection {series['tip_x_mm'][-1]:.3f} mm "
              f"for {series['base_x_mm'][-1]:.3f} mm of base motion")
    return runs


# %% The figure
def plot(runs, png):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for series in runs:
        ax.plot(series["time"], series["tip_x_mm"], label=f"tip, E = {series['young_modulus'] / 1e3:g} kPa")
    ax.plot(runs[0]["time"], runs[0]["base_x_mm"], "k--", linewidth=1, label="base (robot)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("lateral deflection, x (mm)")
    ax.set_title("Needle tip deflection vs gel stiffness (quickstart)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


# %% Main
def main(argv=None):
    args = parse_arguments(sys.argv[1:] if argv is None else argv)
    runs = sweep(args.scenario, args.moduli, args.duration, args.lateral_start)
    plot(runs, args.png)
    print(f"wrote {args.png}")
    if args.data:
        args.data.write_text(json.dumps({"lateral_start": args.lateral_start, "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
