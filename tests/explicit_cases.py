"""The explicit MPC's test cases: the run's fast MPC arguments for a paper case."""

from orchestrator import load_scenario
from orchestrator.pipeline.controllers import inner_controller
from orchestrator.pipeline.identification import identify_plant
from plant_models import open_plant


def controller_arguments(name):
    """(scenario, (discrete model, x bounds, u bounds, du_max)) of the run's fast MPC on case `name`."""
    scenario = load_scenario(name)
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant).model
    fast = inner_controller("fast", scenario, model)
    return scenario, (fast.model, fast.x_bounds, fast.u_bounds, fast.du_max)
