"""The SISO paper case's campaign with extra scenario text, tracked on the FMU: shared by the tracking tests."""

from pathlib import Path

import numpy as np

from orchestrator import load_scenario
from orchestrator.loops.track import track_campaign
from orchestrator.pipeline.identification import identify_plant
from plant_models import open_plant
from solvers.mpc import FastMPC, MPCSettings

ROOT = Path(__file__).resolve().parent.parent


def siso_scenario(tmp_path, extra=""):
    text = (ROOT / "scenarios" / "siso_paper.toml").read_text()
    text = text.split("[[disturbances]]")[0] + extra
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return load_scenario(path)


def track_siso(scenario, tmp_path, recorder=None, settings=None, compiled_cycle=True):
    spec = scenario.plant
    first = spec.product(scenario.campaign[0].product)
    with open_plant(spec, x0=first.x, u0=first.u) as plant:
        model = identify_plant(scenario, plant, cache_dir=tmp_path / "pwa").model
        controller = FastMPC(model.discretize(scenario.control.sample_time), np.column_stack([spec.x_min, spec.x_max]),
                             np.column_stack([spec.u_min, spec.u_max]), spec.du_max, settings or MPCSettings())
        return track_campaign(scenario, plant, controller, recorder=recorder, compiled_cycle=compiled_cycle)


#: A pulse disturbance on d_C_R (format it with time and size).
PULSE = '''
[[disturbances]]
input = "d_C_R"
time = {time}
size = {size}
'''
