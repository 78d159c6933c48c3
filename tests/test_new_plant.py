"""A third-party FMU from nothing to a closed loop, as the README's swap section walks through it: a
Co-Simulation-only FMU built by another tool (FMI 3.0 with pythonfmu3, its time in minutes; FMI 2.0 with
pythonfmu, its time in seconds), its state starting from a parameter; its plant
spec written by ``new-plant``, its products by ``steady-states``, then ``identify``, ``track``,
``schedule`` and ``run``, judged from the recording. Only the scenario (economics, scheduling,
identification and a campaign) is written by hand."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import fsolve

from plant_models import load_spec
from reference_models import vdv_rhs
from viz.inspect import estimation_summary, read_recording, realized_from_recording

DATA = Path(__file__).resolve().parent / "data"

SCENARIO = """
[scenario]
name = "reset_cstr"

[plant]
spec = "plant.toml"

[identification]
cells = { C_R = 16 }
validation_points = 1000
continuity = "reference"
reference = { Q = 0.0 }

[scheduling]
slots = 3
cycle_time = 12.0
quality_margin = { C_R = 0.01 }
transition_steps = 30
max_transition_time = 4.0

[economics.inputs.Q]
price = 20.0
""" + "".join(f"\n[economics.products.{name}]\nproduction_rate = {rate}\ndemand_rate = 20.0\nprice = {price}\n"
              for name, rate, price in (("C", 278.0, 130.0), ("D", 607.0, 125.0), ("E", 1250.0, 120.0))) + "".join(
    f'\n[[campaign]]\nproduct = "{name}"\nhours = {hours}\n' for name, hours in (("C", 0.5), ("E", 1.5), ("C", 2.0)))


def _cli(*args, cwd):
    result = subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                            timeout=600, cwd=cwd)
    assert result.returncode == 0, result.stderr
    return result.stdout


def _track_and_run(folder, cache, campaign, scenario="scenario.toml"):
    """`track` reaches every campaign slot's band; `run` one cycle; what the plant made, read from the recording."""
    track = json.loads(_cli("track", scenario, "--cache-dir", cache, "--save", "track.rrd", "--json",
                            "track.json", cwd=folder) and (folder / "track.json").read_text())
    assert [(s["product"], s["reached"]) for s in track["slots"]] == [(name, True) for name in campaign]
    _cli("run", scenario, "--cache-dir", cache, "--save", "run.rrd", "--json", "run.json", cwd=folder)
    return realized_from_recording(read_recording(folder / "run.rrd"))


#: (tool, script, FMU, new-plant's extra arguments, time unit, start parameter): FMI 3.0 in minutes (the unit
#: read from the FMU's time variable), FMI 2.0 in seconds (FMI 2.0 declares no time variable: given).
FMUS = {"fmi3": ("pythonfmu3", "reset_cstr_fmi3.py", "ResetCstr3", [], "min", "C_R0"),
        "fmi2": ("pythonfmu", "reset_cstr_fmi2.py", "ResetCstr2", ["--time-unit", "s"], "s", "C_R_start")}


@pytest.mark.parametrize("kind", sorted(FMUS))
def test_from_an_fmu_to_a_closed_loop(tmp_path, kind):
    tool, script, fmu, extra, time_unit, start_parameter = FMUS[kind]
    folder = tmp_path
    subprocess.run([sys.executable, "-m", tool, "build", "-f", str(DATA / script), "-d", str(folder)], check=True,
                   capture_output=True, timeout=300)
    out = _cli("new-plant", f"{fmu}.fmu", "--inputs", "Q", "--disturbance", "d_C_R=C_R", "--name", "reset_cstr",
               *extra, cwd=folder)
    spec = load_spec(folder / "plant.toml")
    assert spec.state_names == ["C_R"] and spec.input_names == ["Q"] and [f.name for f in spec.feeds] == ["C_0"]
    assert spec.states[0].start_parameter == start_parameter and "start_parameter" in out
    assert spec.time_unit == time_unit
    _cli("steady-states", "plant.toml", "--at", "C:Q=400", "--at", "D:Q=1000", "--at", "E:Q=2500", "--write",
         cwd=folder)
    spec = load_spec(folder / "plant.toml")
    steady = {p.name: p.x[0] for p in spec.products}
    for name, q in (("C", 400.0), ("D", 1000.0), ("E", 2500.0)):  # eq. 55 at rest: Q/V (1 - C) = k C^3
        assert q / 5000 * (1 - steady[name]) == pytest.approx(2 * steady[name] ** 3, rel=1e-5)
    _cli("steady-states", "plant.toml", cwd=folder)  # the products written are steady states
    (folder / "scenario.toml").write_text(SCENARIO)
    cache = folder / "pwa"
    report = _cli("identify", "scenario.toml", "--cache-dir", cache, cwd=folder)
    assert "exceeds the quality margin" not in report, report
    realized = _track_and_run(folder, cache, ["C", "E", "C"])
    products = realized.cycles[0].products
    assert set(products) == {"C", "D", "E"}
    for name, made in products.items():
        assert made.on_spec >= 0.999 * made.demand, (name, made)
    assert realized.worst_delivery >= 0.999


VDV_SCENARIO = """
[scenario]
name = "vdv_cstr"

[plant]
spec = "plant.toml"

[control]
sample_time = 0.005  # the default threshold (0.08) on the deviation from the plant check's replay of the plan

[scheduling]
slots = 3
cycle_time = 8.0
quality_margin = { C_a = 0.1, C_b = 0.02, T_R = 1.0, T_K = 1.5 }
transition_steps = 20
max_transition_time = 0.6
""" + "".join(f"\n[economics.products.{name}]\nproduction_rate = {rate}\ndemand_rate = {demand}\nprice = {price}\n"
              for name, rate, demand, price in (("A", 80.0, 20.0, 10.0), ("B", 140.0, 30.0, 9.0),
                                                ("C", 220.0, 40.0, 8.0))) + "".join(
    f'\n[[campaign]]\nproduct = "{name}"\nhours = 1.0\n' for name in ("A", "C", "B"))


@pytest.fixture(scope="module")
def vdv_folder(tmp_path_factory):
    """The issue's plant of ordinary size: a jacketed Van de Vusse CSTR (4 states, F multiplying every state,
    Arrhenius rates), FMI 2.0 Co-Simulation by pythonfmu, states started from parameters, time in hours,
    walked through new-plant and steady-states as the README says; the scenario names no cells."""
    folder = tmp_path_factory.mktemp("vdv")
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(DATA / "vdv_cstr_fmi2.py"), "-d",
                    str(folder)], check=True, capture_output=True, timeout=300)
    _cli("new-plant", "VdvCstr2.fmu", "--inputs", "F,Q_dot", "--disturbance", "d_C_b=C_b", "--name", "vdv_cstr",
         "--time-unit", "h", cwd=folder)
    spec = load_spec(folder / "plant.toml")
    assert spec.state_names == ["C_a", "C_b", "T_R", "T_K"] and spec.input_names == ["F", "Q_dot"]
    t_r = next(s for s in spec.states if s.name == "T_R")
    assert t_r.start_parameter == "T_R_start" and (t_r.min, t_r.max) == (0.0, 2 * 114.2)  # from the start
    text = (folder / "plant.toml").read_text()  # the user widens the assumed input bounds, as the spec asks
    text = re.sub(r'(name = "F"\n)min = .*\nmax = .*\n', r"\1min = 2.0\nmax = 30.0\n", text)
    text = re.sub(r'(name = "Q_dot"\n)min = .*\nmax = .*\n', r"\1min = -3000.0\nmax = 0.0\n", text)
    (folder / "plant.toml").write_text(text)
    _cli("steady-states", "plant.toml", "--at", "A:F=8,Q_dot=-1500", "--at", "B:F=14,Q_dot=-1100", "--at",
         "C:F=22,Q_dot=-2000", "--write", cwd=folder)
    spec = load_spec(folder / "plant.toml")
    for product, u in zip(spec.products, ((8.0, -1500.0), (14.0, -1100.0), (22.0, -2000.0))):
        at_rest = fsolve(lambda x, u=u: vdv_rhs([[*x, *u]])[0], product.x, xtol=1e-13)  # the equations written out
        np.testing.assert_allclose(product.x, at_rest, rtol=1e-5)
    (folder / "scenario.toml").write_text(VDV_SCENARIO)
    return folder


def _realized_on_spec(realized, folder):
    products = realized.cycles[0].products
    assert set(products) == {"A", "B", "C"}
    for name, made in products.items():
        assert made.on_spec >= 0.999 * made.demand, (name, made)
        assert made.hours_in_band >= 0.99 * made.hours_producing, (name, made)
    run = json.loads((folder / "run.json").read_text())
    assert not run["reschedules"], run["reschedules"]  # undisturbed: the plant follows what the check replayed
    planned = run["nominal"]["economics"]["profit"]
    assert realized.cycles[0].profit == pytest.approx(planned, rel=0.01)  # realized within 1 % of the plan


def test_a_four_state_two_input_plant_with_no_cells_from_the_fmu_to_a_closed_loop(vdv_folder):
    """Identification probes the plant's structure and refines by itself; the plan is followed on the plant."""
    folder = vdv_folder
    cache = folder / "pwa"
    report = json.loads(_cli("identify", "scenario.toml", "--cache-dir", cache, "--json", "fit.json", cwd=folder)
                        and (folder / "fit.json").read_text())["report"]
    assert report["method"] == "adaptive" and report["partitioned"] == ["C_a", "C_b", "T_R", "F"]
    assert report["stopped"].startswith("targets reached") and all(row["within"] for row in report["steady_states"])
    _cli("schedule", "scenario.toml", "--cache-dir", cache, cwd=folder)
    _realized_on_spec(_track_and_run(folder, cache, ["A", "C", "B"]), folder)


def test_the_four_state_plant_from_step_test_data_to_a_delivered_cycle(vdv_folder):
    """`experiment` records the default step tests on the FMU; identified from them alone, the model predicts the
    held-out run about as well as the probe model does (within twice its worst state, under one margin), and the
    plan on it is followed on the plant: every demand on spec, judged from the recording."""
    from orchestrator.pipeline.experiment import read_runs
    from orchestrator.pipeline import Pipeline
    from solvers.pwa.data import prediction_error

    folder = vdv_folder
    _cli("experiment", "scenario.toml", "--out", "runs.csv", cwd=folder)
    (folder / "scenario_data.toml").write_text(
        VDV_SCENARIO.replace("[scheduling]", '[identification]\ndata = "runs.csv"\n\n[scheduling]', 1))
    cache = folder / "pwa_data"
    report = json.loads(_cli("identify", "scenario_data.toml", "--cache-dir", cache, "--json", "fit_data.json",
                             cwd=folder) and (folder / "fit_data.json").read_text())["report"]
    assert report["source"] == "data"
    data_margins = report["prediction"]["rms_margins"]
    probes = Pipeline(folder / "scenario.toml", cache_dir=folder / "pwa")
    held_out = read_runs(folder / "runs.csv", probes.scenario.plant.state_names, probes.scenario.plant.input_names)[-1]
    probe_margins = prediction_error(probes.model, [held_out], probes.problem.quality_margin)["rms_margins"]
    assert max(data_margins) < 1.0 and max(data_margins) <= 2 * max(probe_margins), (data_margins, probe_margins)
    _cli("schedule", "scenario_data.toml", "--cache-dir", cache, cwd=folder)
    _realized_on_spec(_track_and_run(folder, cache, ["A", "C", "B"], scenario="scenario_data.toml"), folder)


VDV_INSTRUMENTS = """
[measurements]
seed = 3
[measurements.T_R]
noise = 0.1
[measurements.T_K]
noise = 0.1
[measurements.C_a]
period = 0.2
dead_time = 0.1
noise = 0.01
[measurements.C_b]
period = 0.2
dead_time = 0.1
noise = 0.005
"""


def test_the_four_state_data_model_delivers_from_its_instruments_at_the_default_tuning(vdv_folder):
    """Thermometers on reactor and jacket every step (0.1 K) and an analyzer of C_a and C_b every 0.2 h, 0.1 h late:
    on the model identified from the step tests, the loop works from the Kalman filter's estimate at its default
    tuning (no bias_gain: the filter's disturbances replace the controller's bias) and delivers every demand,
    judged on the FMU's true states in the recording."""
    folder = vdv_folder
    if not (folder / "runs.csv").exists():
        _cli("experiment", "scenario.toml", "--out", "runs.csv", cwd=folder)
    text = VDV_SCENARIO.replace("[scheduling]", '[identification]\ndata = "runs.csv"\n\n[scheduling]', 1)
    (folder / "scenario_measured.toml").write_text(text + VDV_INSTRUMENTS)
    cache = folder / "pwa_data"
    _cli("run", "scenario_measured.toml", "--cache-dir", cache, "--save", "measured.rrd", cwd=folder)
    recording = read_recording(folder / "measured.rrd")
    realized = realized_from_recording(recording)
    assert realized.worst_delivery >= 0.995, realized
    errors = estimation_summary(recording)
    assert set(errors) == {"C_a", "C_b", "T_R", "T_K"} and errors["C_b"]["samples"] == 41
    assert all(e["rms"] < 0.5 * e["margin"] for e in errors.values()), errors


SERIES_SCENARIO = """
[scenario]
name = "vdv_series"

[plant]
spec = "plant.toml"

[control]
sample_time = 0.005  # the default threshold

[scheduling]
slots = 3
cycle_time = 8.0
quality_margin = { C_a1 = 0.1, C_b1 = 0.03, T_1 = 1.0, C_a2 = 0.1, C_b2 = 0.02, T_2 = 1.0 }
transition_steps = 20
max_transition_time = 0.6
""" + "".join(f"\n[economics.products.{name}]\nproduction_rate = {rate}\ndemand_rate = {demand}\nprice = {price}\n"
              for name, rate, demand, price in (("A", 100.0, 20.0, 10.0), ("B", 150.0, 30.0, 9.0),
                                                ("C", 220.0, 40.0, 8.0)))


def test_six_states_are_planned_as_a_large_model_and_the_plant_follows_the_plan(tmp_path):
    """Two jacketed Van de Vusse CSTRs in series (six states): the adaptive model (its first fit's steady states
    along the product paths miss the plant's, so it is fitted again sampling where the plant rests) has 48 pieces
    with its steady states along the product paths within 0.5 margins of the plant's; its hull would carry more
    dynamics coefficients per step than LARGE_HULL_SIZE, so the pairs are planned with big-M in two processes
    (each pair stops at the node limit: the plan does not depend on the machine's load); the undisturbed cycle does
    not re-plan and makes every demand on spec, judged from the recording."""
    from solvers.scheduling.problem import LARGE_HULL_SIZE

    folder = tmp_path
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(DATA / "vdv_series_fmi2.py"), "-d",
                    str(folder)], check=True, capture_output=True, timeout=300)
    _cli("new-plant", "VdvSeries2.fmu", "--inputs", "F,Q_dot", "--name", "vdv_series", "--time-unit", "h", cwd=folder)
    text = (folder / "plant.toml").read_text()
    text = re.sub(r'(name = "F"\n)min = .*\nmax = .*\n', r"\1min = 2.0\nmax = 40.0\n", text)
    text = re.sub(r'(name = "Q_dot"\n)min = .*\nmax = .*\n', r"\1min = -3000.0\nmax = 3000.0\n", text)
    (folder / "plant.toml").write_text(text)
    _cli("steady-states", "plant.toml", "--at", "A:F=10,Q_dot=-500", "--at", "B:F=15,Q_dot=0", "--at",
         "C:F=22,Q_dot=500", "--write", cwd=folder)
    (folder / "scenario.toml").write_text(SERIES_SCENARIO)
    cache = folder / "pwa"
    _cli("identify", "scenario.toml", "--cache-dir", cache, "--json", "fit.json", cwd=folder)
    metrics = json.loads((folder / "fit.json").read_text())["model"]["metrics"]
    pieces = metrics["pieces"]
    assert pieces * 6 * (6 + 2) > LARGE_HULL_SIZE, pieces
    assert pieces == 48 and metrics["path_defect_margins"] <= 0.5, metrics["path_defect_margins"]
    _cli("schedule", "scenario.toml", "--cache-dir", cache, "--json", "plan.json", cwd=folder)
    plan = json.loads((folder / "plan.json").read_text())
    assert not [t["status"] for t in plan["solver"]["transitions"] if "Time limit" in t["status"]]  # the node limit
    _cli("run", "scenario.toml", "--cache-dir", cache, "--save", "run.rrd", "--json", "run.json", cwd=folder)
    run = json.loads((folder / "run.json").read_text())
    assert not run["reschedules"], run["reschedules"]
    realized = realized_from_recording(read_recording(folder / "run.rrd"))
    for name, made in realized.cycles[0].products.items():
        assert made.on_spec >= 0.999 * made.demand and made.hours_in_band >= 0.99 * made.hours_producing, (name, made)
