"""Misuses of the isoneedle API that `mypy --strict` must reject through the stubs: each line ending
in the comment "E: text" must have an error containing that text, and no other line an error
(python.typing). Never run.
"""
import isoneedle

scenario = isoneedle.load_scenario(3.5)  # E: Argument 1 to "load_scenario" has incompatible type "float"
loop = isoneedle.ControlLoop(scenario, method="fast")  # E: Argument "method" to "ControlLoop" has incompatible type
output = loop.update("0.02")  # E: Argument 1 to "update" of "ControlLoop" has incompatible type "str"
step: str = output["step"]  # E: Incompatible types in assignment (expression has type "int", variable has type "str")
output["no_such_key"]  # E: TypedDict "_ControlOutput" has no key "no_such_key"
scenario.duration = 2.0  # E: Property "duration" defined in "Scenario" is read-only
edited = scenario.replace(3)  # E: Argument 1 to "replace" of "Scenario" has incompatible type "int"
name: int = isoneedle.InsertionSimulation(scenario).tissue_name(0)  # E: Incompatible types in assignment
