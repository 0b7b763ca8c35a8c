"""A small program using the isoneedle API with annotations: `mypy --strict` must accept it, and the
types it asserts (typing.assert_type) are those of python/isoneedle/_isoneedle.pyi. It also runs
(python.typing runs it after mypy): a sweep of two stiffnesses of the quickstart's gel, a few steps
each, and a control loop as a context manager.
"""
import pathlib
from typing import Any, assert_type

import numpy as np
import numpy.typing as npt

import isoneedle

QUICKSTART = pathlib.Path(__file__).resolve().parents[3] / "scenarios" / "quickstart.jsonc"
Array = npt.NDArray[np.float64]


def lateral_deflection_mm(scenario: isoneedle.Scenario, steps: int) -> list[float]:
    sim = isoneedle.InsertionSimulation(scenario, backend="cpu")
    tip0 = sim.needle_positions()[-1]
    deflection: list[float] = []
    for _ in range(steps):
        sim.command_end_effector(scenario.time_step * 0.0075 * scenario.needle_direction, np.zeros(3))
        report = sim.step()
        assert_type(report["tip"], Array)
        assert_type(report["times_ms"]["total"], float)
        assert_type(report["events"], list[str])
        deflection.append(1e3 * float(report["tip"][0] - tip0[0]))
    exported = sim.step(export=True)
    assert_type(exported["system"]["lambda"], Array)
    assert_type(exported["system"]["A"][0][3], tuple[int, int])
    return deflection


def main() -> None:
    base = isoneedle.load_scenario(QUICKSTART)
    runs: dict[float, list[float]] = {}
    for modulus in (15e3, 30e3):
        edited = base.replace({"tissues/0/material/young_modulus": modulus, "control/method": "none"}, duration=1.0)
        assert_type(edited, isoneedle.Scenario)
        document = edited.to_dict()
        assert_type(document, dict[str, Any])
        assert isoneedle.Scenario.from_dict(document, base_dir=edited.base_dir) == edited
        runs[modulus] = lateral_deflection_mm(edited, 3)
    try:
        base.replace({"tissues/0/material/young_modulus": -1.0})
    except isoneedle.InputError as error:
        assert "quickstart.jsonc:/tissues/0/material/young_modulus" in str(error)

    with isoneedle.ControlLoop(base, method="iso", deadline_ms=1e9, record_system=True) as loop:
        output = loop.update(loop.time_step, ee_position=loop.initial_end_effector_position)
        assert_type(output["degraded"]["unsafe"], bool)
        assert_type(output["command"]["position"], Array)
        assert_type(loop.system()["W_O"], list[Array])
        record = loop.last_record()
        assert_type(record, isoneedle.StepRecord)
        assert_type(record.distance_mm, float)
        assert_type(loop.timing()["p99_ms"], float)
    assert loop.closed
    print(f"isoneedle {isoneedle.__version__}: {len(runs)} runs, step {output['step']}, tip {output['tip']}")


if __name__ == "__main__":
    main()
