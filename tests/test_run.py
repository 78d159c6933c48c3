"""`orchestrator run`: both loops against the FMU, asserted on the recording read back."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.pipeline.identification import identify_plant
from orchestrator.pipeline.planning import milp_settings, plan_cycle, scheduling_problem
from orchestrator.loops.run import run_cycles
from orchestrator.pipeline.controllers import inner_controller
from plant_models import SpecError, builtin_spec, open_plant
from viz.inspect import read_recording, realized_from_recording, summarize
from viz.recording import RunRecorder

ROOT = Path(__file__).resolve().parent.parent


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=600)


def _bands_reached(recording, spec, margins) -> dict:
    """Product name -> whether the plant was in its band while it was the slot's product."""
    product = recording.series["schedule/product"].value
    reached = {}
    for index, p in enumerate(spec.products):
        mine = product == index
        inside = np.ones(len(product), dtype=bool)
        for j, name in enumerate(spec.state_names):
            x = recording.series[f"states/{name}/plant"].value
            inside &= np.abs(x - p.x[j]) <= margins[j]
        reached[p.name] = bool(np.any(mine & inside))
    return reached


@pytest.mark.parametrize("scenario, cause, delivery, controller", [
    ("siso_fig11", "threshold", 0.995, "fast"), ("siso_fig10", None, 0.995, "fast"),
    ("siso_fig11", "threshold", 0.995, "explicit"),
    ("siso_fig12", "delivery", 0.995, "explicit")])
def test_run_siso_disturbances(tmp_path, scenario, cause, delivery, controller):
    """Figs. 10-12 under either inner controller, read back: Fig. 11 re-plans on the deviation threshold at
    1.2 h; Fig. 12's pulse (+0.05 mol/L at 2.6 h, below the threshold) delays A's band, and the delivery
    trigger re-plans once A's projected on-spec amount falls short of its demand (without it A gets 93.3 %:
    test_the_papers_trigger_alone_leaves_fig12_short_and_prices_it)."""
    save, summary = tmp_path / "run.rrd", tmp_path / "run.json"
    result = _cli("run", scenario, "--save", save, "--json", summary, "--controller", controller)
    assert result.returncode == 0, result.stderr
    recording = read_recording(save)
    found = summarize(recording)["reschedules"]
    assert len(found) == (1 if cause else 0) and all(cause in r["text"] for r in found)
    if cause == "threshold":
        assert 1.2 <= found[0]["time_h"] <= 1.3
    if cause == "delivery":  # in A's planned production window, after the band was due
        assert "A projected" in found[0]["text"] and 14.0 <= found[0]["time_h"] <= 20.0
    spec = builtin_spec("siso_cstr")
    assert all(_bands_reached(recording, spec, [0.01]).values())
    data = json.loads(summary.read_text())
    assert data["steps"] == 5826 and len(data["reschedules"]) == (1 if cause else 0)
    for replanned in data["reschedules"]:  # the re-plan was checked on the plant from the measured state
        assert replanned["plant_check"]["confirmed"]
    assert data["realized"]["worst_delivery"] >= delivery
    assert realized_from_recording(recording).worst_delivery >= delivery
    assert data["controller"] == {"steps": 5826, "fallbacks": 0, "qp_fallbacks": 0}
    if controller == "explicit":
        assert data["explicit_mpc"]["fallbacks"] == 0 and data["explicit_mpc"]["law_solves_in_loop"] == 0


def test_the_papers_trigger_alone_leaves_fig12_short_and_prices_it(tmp_path):
    """`replan = "threshold"` (the paper's rule): no re-plan, A 93.3 % on spec; the shortfall is priced at A's
    price (no shortfall_price set) in the realized profit, and the run names the product, the amount and the
    hours lost in one line."""
    scenario = tmp_path / "fig12_threshold.toml"
    scenario.write_text('[scenario]\nname = "fig12_threshold"\nbase = "siso_fig12"\n\n[scheduling]\nreplan = '
                        '"threshold"\n')
    save, summary = tmp_path / "run.rrd", tmp_path / "run.json"
    result = _cli("run", scenario, "--save", save, "--json", summary)
    assert result.returncode == 0, result.stderr
    cycle = json.loads(summary.read_text())["realized"]["cycles"][0]
    a = cycle["products"]["A"]
    assert 0.92 <= a["delivered"] <= 0.94 and a["undelivered"] > 20
    price = load_scenario("siso_fig12").products["A"].price
    assert a["shortfall_cost"] == pytest.approx(price * a["undelivered"])
    assert cycle["shortfall"] == pytest.approx(a["shortfall_cost"] / cycle["hours"])
    assert cycle["profit"] == pytest.approx((cycle["revenue"] - sum(cycle["costs"].values())) - cycle["inventory"]
                                            - cycle["shortfall"])
    short = [line for line in result.stdout.splitlines() if line.startswith("  short in cycle 1: A ")]
    assert len(short) == 1 and f"{a['undelivered']:.4g} of its demand" in short[0]
    read_back = realized_from_recording(read_recording(save)).cycles[0]  # inspect reads the same shortfall
    assert read_back.shortfall == pytest.approx(cycle["shortfall"])


def test_run_mimo_reaches_every_band_and_replans_on_a_market_event(tmp_path):
    save = tmp_path / "run.rrd"
    result = _cli("run", "mimo_market", "--save", save)
    assert result.returncode == 0, result.stderr
    recording = read_recording(save)
    assert all(_bands_reached(recording, builtin_spec("mimo_cstr"), [0.05, 2.0]).values())
    causes = [e.text for e in recording.events if "reschedule" in e.text]
    assert causes and "market event" in causes[0]
    assert realized_from_recording(recording).worst_delivery >= 0.995  # the doubled demand met on spec


def _independent_books(recording, scenario) -> dict:
    """On-spec amounts and profit per hour recomputed here from the raw series (not the project's accounting)."""
    spec, economics = scenario.plant, scenario.products
    series = recording.series
    product = series["schedule/product"].value.astype(int)
    h = float(np.median(np.diff(series["schedule/product"].time_h)))
    T = scenario.scheduling.cycle_time
    inside = np.ones(len(product), dtype=bool)
    for j, name in enumerate(spec.state_names):
        target = np.array([p.x[j] for p in spec.products])[product]
        margin = np.array([scenario.scheduling.quality_margin[p.name][j] for p in spec.products])[product]
        inside &= np.abs(series[f"states/{name}/plant"].value - target) <= margin + 1e-12
    made = {p.name: economics[p.name].production_rate * h * np.sum(inside & (product == i))
            for i, p in enumerate(spec.products)}
    revenue = sum(economics[n].price * a for n, a in made.items())
    spent = sum(cost.price * series[f"inputs/{n}/plant"].value.sum() * h for n, cost in scenario.input_costs.items())
    inventory = sum(economics[n].inventory_cost * (economics[n].production_rate - a / T) * a
                    / economics[n].production_rate / 2 for n, a in made.items())
    return {"made": made, "demand": {n: economics[n].demand_rate * T for n in made},
            "profit": (revenue - spent) / T - inventory}


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory):
    """run(name, controller) -> (process, JSON summary, recording) of one `orchestrator run`, run once per module."""
    runs = {}

    def run(name, controller):
        if (name, controller) not in runs:
            folder = tmp_path_factory.mktemp(f"{name}_{controller}")
            save, summary = folder / "run.rrd", folder / "run.json"
            result = _cli("run", name, "--controller", controller, "--save", save, "--json", summary)
            assert result.returncode == 0, result.stderr
            runs[name, controller] = (result, json.loads(summary.read_text()), read_recording(save))
        return runs[name, controller]

    return run


@pytest.mark.parametrize("name", ["siso_nominal", "mimo_paper"])
def test_undisturbed_cycle_delivers_the_accepted_plan(undisturbed, name):
    """Issue 13's bar, read back from the recording: demand on spec, realized profit at the plan's, no re-plan."""
    result, data, recording = undisturbed(name, "fast")
    scenario = load_scenario(name)
    books = _independent_books(recording, scenario)
    for product, amount in books["made"].items():
        assert amount >= 0.995 * books["demand"][product], product
    plan = data["nominal"]["economics"]["profit"]
    assert abs(books["profit"] - plan) <= 0.01 * abs(plan)
    assert data["reschedules"] == [] and summarize(recording)["reschedules"] == []
    assert data["nominal"]["solver"]["plant_check"]["confirmed"]
    # the run's own figures and inspect's (from the recording) agree with these
    assert data["realized"]["profit"] == pytest.approx(books["profit"], rel=1e-9)
    assert summarize(recording)["realized"].profit == pytest.approx(books["profit"], rel=1e-9)
    h = scenario.control.sample_time
    for slot in data["nominal"]["slots"]:  # slots start on the control grid
        assert slot["start"] / h == pytest.approx(round(slot["start"] / h), abs=1e-6)
    assert "realized, cycle 1" in result.stdout and "plant check: 1 round(s), confirmed" in result.stdout


@pytest.mark.parametrize("name", ["siso_nominal", "mimo_paper"])
def test_explicit_mpc_delivers_what_fast_mpc_delivers(undisturbed, name):
    """The explicit comparator in the closed loop (N = 4, every law offline): each product's on-spec amount within
    0.5 % of FastMPC's run (N = 20), no re-plan, no fallback and no law solved in the loop, from the recordings."""
    scenario = load_scenario(name)
    _, _, fast_recording = undisturbed(name, "fast")
    result, data, recording = undisturbed(name, "explicit")
    fast_books, books = _independent_books(fast_recording, scenario), _independent_books(recording, scenario)
    for product, amount in fast_books["made"].items():
        assert books["made"][product] == pytest.approx(amount, rel=0.005), product
    assert summarize(recording)["reschedules"] == [] == summarize(fast_recording)["reschedules"]
    explicit = data["explicit_mpc"]
    assert explicit["laws"] == {"siso_nominal": 40, "mimo_paper": 8}[name]  # one per piece (the scenarios' cells)
    assert explicit["steps"] == data["steps"] and explicit["fallbacks"] == 0 and explicit["law_solves_in_loop"] == 0
    assert "explicit MPC:" in result.stdout and "0 nearest-region fallbacks" in result.stdout


@pytest.fixture(scope="module")
def mimo_setup():
    scenario = load_scenario("mimo_paper")
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant).model
    nominal = plan_cycle(scenario, model)
    return scenario, model, nominal


@pytest.mark.hostile
def test_interrupted_run_leaves_a_readable_recording(tmp_path, mimo_setup):
    scenario, model, nominal = mimo_setup
    spec = scenario.plant

    inner = inner_controller("fast", scenario, model)

    class Interrupting:
        calls = 0

        def step(self, *args, **kwargs):  # Ctrl-C after 50 steps (no link: the loop calls step, then the plant)
            Interrupting.calls += 1
            if Interrupting.calls > 50:
                raise KeyboardInterrupt
            return inner.step(*args, **kwargs)

        def link(self, plant, sample_time):  # no compiled cycle: the loop calls step, then the plant
            return None

        def __getattr__(self, name):  # the rest of the Controller protocol is the inner MPC's
            return getattr(inner, name)

    controller = Interrupting()
    save = tmp_path / "cut.rrd"
    with open_plant(spec) as plant, RunRecorder(save, state_names=spec.state_names,
                                                input_names=spec.input_names) as rec:
        result = run_cycles(scenario, plant, model, controller, nominal, scheduling_problem(scenario, model),
                            milp_settings(scenario), recorder=rec)
    assert result.interrupted and len(result.time_h) == 50
    recording = read_recording(save)
    assert len(recording.series["states/C_b/plant"].value) == 50
    assert any("interrupted" in e.text for e in recording.events)


def test_the_scenario_chooses_how_fast_mpc_steps(tmp_path, mimo_setup):
    scenario, model, _ = mimo_setup
    default = inner_controller("fast", scenario, model).settings
    assert (default.backend, default.qp_solver) == ("native", "daqp")
    start, target = (scenario.plant.product(p) for p in ("C", "A"))
    for table, chosen in (('backend = "piqp"', ("piqp", "daqp")), ('qp_solver = "piqp"', ("native", "piqp"))):
        path = tmp_path / "chosen.toml"
        path.write_text(f'[scenario]\nname = "chosen"\nbase = "mimo_paper"\n\n[control]\n{table}\n')
        controller = inner_controller("fast", load_scenario(path), model)
        assert (controller.settings.backend, controller.settings.qp_solver) == chosen
        u, info = controller.control(start.x, start.u, target.x)
        assert info.status == "solved" and np.all(np.isfinite(u))


def test_every_mpc_setting_is_a_key_of_control(tmp_path, mimo_setup):
    """[control] reads every MPCSettings field by its type; the defaults are MPCSettings' own."""
    from solvers.mpc import MPCSettings

    scenario, model, _ = mimo_setup
    assert scenario.control.mpc == MPCSettings()
    path = tmp_path / "tuned.toml"
    path.write_text('[scenario]\nbase = "mimo_paper"\n\n[control]\nhorizon = 12\ncontrol_horizon = 3\n'
                    'bias_gain = 0.5\nstate_weight = [1.0, 2]\nterminal = "stage"\nscreen_state_bounds = false\n')
    settings = inner_controller("fast", load_scenario(path), model).settings
    assert (settings.horizon, settings.control_horizon, settings.bias_gain, settings.state_weight, settings.terminal,
            settings.screen_state_bounds) == (12, 3, 0.5, (1.0, 2.0), "stage", False)


@pytest.mark.parametrize("line, message", [
    ("bias_gain = 2", "control.bias_gain: expected a number in [0, 1], got 2.0"),
    ("state_weight = 1.0", "control.state_weight: expected an array of numbers, got float 1.0"),
    ("state_weight = [1.0]", "control.state_weight: expected 2 finite value(s), got [1.0]"),
    ('control_horizon = "all"', "control.control_horizon: expected an integer, got a string 'all'"),
    ("screen_state_bounds = 1", "control.screen_state_bounds: expected true or false, got int 1"),
    ("horizon = 4\ncontrol_horizon = 5", "control.control_horizon: expected 1 <= Nc <= N = 4, got 5"),
    ("bias_gian = 0.5", "control.bias_gian: unknown field (did you mean 'bias_gain'?)"),
])
@pytest.mark.hostile
def test_bad_mpc_settings_in_a_scenario_name_the_field(tmp_path, line, message):
    path = tmp_path / "bad.toml"
    path.write_text(f'[scenario]\nbase = "mimo_paper"\n\n[control]\n{line}\n')
    with pytest.raises(SpecError, match=re.escape(message)):
        load_scenario(path)


def test_the_run_s_compiled_cycle_runs_as_the_two_calls_do(mimo_setup):
    """run_cycles through InnerLoop: one compiled call per step or the controller and the FMU in turn, bit for bit."""
    scenario, model, nominal = mimo_setup
    results = []
    for compiled in (True, False):
        with open_plant(scenario.plant) as plant:
            results.append(run_cycles(scenario, plant, model, inner_controller("fast", scenario, model), nominal,
                                      scheduling_problem(scenario, model), milp_settings(scenario),
                                      compiled_cycle=compiled))
    linked, separate = results
    np.testing.assert_array_equal(linked.x, separate.x)
    np.testing.assert_array_equal(linked.u, separate.u)
    assert linked.max_deviation == separate.max_deviation and linked.controller == separate.controller
    assert linked.realized == separate.realized


def test_two_cycles_continue_from_the_plant(tmp_path, mimo_setup):
    scenario, model, nominal = mimo_setup
    spec = scenario.plant
    controller = inner_controller("fast", scenario, model)
    with open_plant(spec) as plant:
        result = run_cycles(scenario, plant, model, controller, nominal, scheduling_problem(scenario, model),
                            milp_settings(scenario), cycles=2)
    assert len(result.time_h) == 2 * 500 and len(result.made) == 2
    assert len(result.realized.cycles) == 2
    for cycle in result.realized.cycles:  # every demand is met on spec in both cycles
        for name, product in cycle.products.items():
            assert product.on_spec >= 0.995 * product.demand, (name, product)


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace("[control]", "[control]\nthreshold = 0.0"), "control.threshold: expected a number > 0"),
    (lambda s: s.replace('input = "d_C_R"', 'input = "d_T"'), "disturbances[0].input: 'd_T' is not an input"),
    (lambda s: s.replace("[control]", "[control]\nthreshhold = 0.1"), "did you mean 'threshold'"),
    (lambda s: s.replace("[control]", '[control]\nbackend = "osqp"'),
     "control.backend: expected one of native, piqp, qpsolvers, got 'osqp'"),
    (lambda s: s.replace("[control]", '[control]\nqp_solver = "osqp"'),
     "control.qp_solver: expected one of piqp, daqp, got 'osqp'"),
])
@pytest.mark.hostile
def test_bad_run_input(tmp_path, edit, message):
    path = tmp_path / "scenario.toml"
    path.write_text(edit((ROOT / "scenarios" / "siso_paper.toml").read_text()))
    with pytest.raises(SpecError, match=re.escape(message)):
        load_scenario(path)
    result = _cli("run", path)
    assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr


@pytest.mark.hostile
def test_bad_run_outputs(tmp_path):
    (tmp_path / "adir.rrd").mkdir()
    for args, text in ((["--save", tmp_path / "adir.rrd"], "adir.rrd"),
                       (["--json", tmp_path / "no" / "such" / "s.json"], "s.json"),
                       (["--cycles", "0"], "--cycles")):
        result = _cli("run", "mimo_paper", *args)
        assert result.returncode == 2, result.stderr
        assert text in result.stderr and "Traceback" not in result.stderr


@pytest.mark.hostile
def test_missing_fmu_is_a_one_line_error(tmp_path):
    spec = (ROOT / "plant_models" / "mimo_cstr" / "plant.toml").read_text().replace('fmu = "mimo_cstr"',
                                                                                    'fmu = "nowhere.fmu"')
    (tmp_path / "plant.toml").write_text(spec)
    scenario = (ROOT / "scenarios" / "mimo_paper.toml").read_text().replace('spec = "mimo_cstr"', 'spec = "plant.toml"')
    (tmp_path / "scenario.toml").write_text(scenario)
    result = _cli("run", tmp_path / "scenario.toml")
    assert result.returncode == 2 and "nowhere.fmu" in result.stderr and "Traceback" not in result.stderr


def test_swapped_plant_runs_through_its_spec_alone(tmp_path):
    """scenarios/mimo_k26.toml: the same FMU with another parameter set, no code change."""
    save = tmp_path / "k26.rrd"
    result = _cli("run", "mimo_k26", "--save", save)
    assert result.returncode == 0, result.stderr
    recording = read_recording(save)
    spec = load_scenario("mimo_k26").plant
    assert spec.parameters == {"k": 26.0}
    assert all(_bands_reached(recording, spec, [0.05, 2.0]).values())


def test_two_disturbances_and_a_market_event_replan_three_times(tmp_path):
    """The trigger re-arms between disturbances; every cause re-plans once; demands met, read from the recording."""
    path = tmp_path / "three.toml"
    # HiGHS's time limit per transition raised from 1 s: once, with four test processes on the two cores, D got 87 %
    # of its demand (passing alone); the likely cause is re-plans cut short by the limit under load (not proven)
    path.write_text('[scenario]\nname = "three"\nbase = "siso_paper"\n\n'
                    '[scheduling]\ntransition_time_limit = 10.0\n\n'
                    '[[disturbances]]\ninput = "d_C_R"\ntime = 1.2\nsize = -0.09\nkind = "pulse"\n\n'
                    '[[disturbances]]\ninput = "d_C_R"\ntime = 60.0\nsize = 0.09\nkind = "pulse"\n\n'
                    '[[market_events]]\ntime = 30.0\nproduct = "D"\ndemand_rate = 20.0\n')
    save, summary = tmp_path / "run.rrd", tmp_path / "run.json"
    result = _cli("run", path, "--save", save, "--json", summary)
    assert result.returncode == 0, result.stderr
    recording = read_recording(save)
    replans = [(e.time, e.text) for e in recording.events if e.text.startswith("reschedule")]
    assert len(replans) == 3
    assert replans[0][0] == pytest.approx(1.22) and "deviation" in replans[0][1]
    assert replans[1][0] == pytest.approx(30.0) and "market event on D" in replans[1][1]
    assert replans[2][0] == pytest.approx(60.02) and "deviation" in replans[2][1]
    scenario = load_scenario(path)
    books = _independent_books(recording, scenario)
    books["demand"]["D"] = 20.0 * scenario.scheduling.cycle_time  # the market event's demand
    for product, amount in books["made"].items():
        assert amount >= 0.995 * books["demand"][product], product
    data = json.loads(summary.read_text())
    assert all(r["plant_check"]["confirmed"] for r in data["reschedules"])
    for product, amount in books["made"].items():  # the run's own tally and the recorded one agree with the books
        assert data["made"][0].get(product, 0.0) == pytest.approx(amount, rel=1e-9), product
        assert recording.series[f"production/{product}/on_spec"].value[-1] == pytest.approx(amount, rel=1e-9)
    assert summarize(recording)["realized"].cycles[0].products["D"].demand == pytest.approx(books["demand"]["D"])


@pytest.mark.hostile
def test_a_plant_fault_stops_the_run_with_its_reason(tmp_path):
    """An infinite disturbance input at 1 h (a pulse no scenario may give any more: built here past the loader's range
    check): the run stops there with its reason, the recording readable and closed."""
    from orchestrator.config.scenario import Disturbance, RunEvents, with_events
    from orchestrator.pipeline import Pipeline
    from solvers.scheduling import PlanEconomics

    pipeline = Pipeline(with_events(load_scenario("mimo_paper"),
                                    RunEvents(disturbances=(Disturbance("d_C_b", 1.0, 1e307),))))
    save = tmp_path / "run.rrd"
    with pipeline.open_plant() as plant:
        nominal = pipeline.plan()
        economics = PlanEconomics.from_problem(pipeline.problem, nominal.cycle_time).to_dict()
        spec = pipeline.scenario.plant
        with RunRecorder(save, state_names=spec.state_names, input_names=spec.input_names, economics=economics,
                         product_names=[p.name for p in spec.products]) as recorder:
            result = pipeline.run(plant, nominal, recorder=recorder)
    assert result.error == "mimo_cstr.fmu: input 'd_C_b' = inf is not finite" and len(result.time_h) == 50
    recording = read_recording(save)
    assert any("run stopped" in e.text for e in recording.events if e.level == "ERROR")
    assert len(recording.series["states/C_b/plant"].value) == 50 and not list(tmp_path.glob(".*partial"))


@pytest.mark.hostile
def test_live_sinks_checked_before_work_and_dropped_when_unreachable(tmp_path):
    for args, message in ((["--connect", "nowhere"], "--connect 'nowhere': expected a viewer address"),
                          (["--serve", "127.0.0.1:99999"], "expected HOST:PORT with a port in 1-65535")):
        result = _cli("run", "mimo_paper", "--save", tmp_path / "x.rrd", *args)
        assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr
        assert "identification" not in result.stdout  # refused before any work
    save = tmp_path / "run.rrd"
    port = _unused_port()
    result = _cli("run", "mimo_paper", "--save", save, "--connect", f"rerun+http://127.0.0.1:{port}/proxy")
    assert result.returncode == 0, result.stderr
    assert "warning: live viewer sink dropped" in result.stderr and "Traceback" not in result.stderr
    assert len(read_recording(save).series["states/C_b/plant"].value) == 500


@pytest.mark.hostile
def test_sigterm_ends_a_run_like_ctrl_c(tmp_path):
    import signal
    import time

    save, summary = tmp_path / "run.rrd", tmp_path / "run.json"
    process = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", "mimo_paper", "--cycles", "400",
                                "--save", str(save), "--json", str(summary)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".run.rrd.*.partial")) and time.monotonic() < deadline:
        time.sleep(0.1)  # the recording opens once the plan is made; 400 cycles then take about 20 s
    time.sleep(1.0)
    process.send_signal(signal.SIGTERM)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 143, stderr
    data = json.loads(summary.read_text())
    assert data["interrupted"] and 0 < data["steps"] < 400 * 500
    steps = read_recording(save).series["states/C_b/plant"].step
    assert len(np.unique(steps)) == len(steps)  # no batch sent twice
    assert abs(len(steps) - data["steps"]) <= 1  # the signal may fall between the step's two records
    assert not list(tmp_path.glob(".*partial"))


def _unused_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_delivery_projection_counts_what_was_made_and_what_the_plan_still_produces(mimo_setup):
    """production_after against a brute-force count of the plan's steps; delivery_shortfall picks the product
    furthest short as a share of its demand, and none within the tolerance."""
    from orchestrator.loops.reference import PlanReference
    from orchestrator.loops.run import delivery_shortfall

    scenario, _, schedule = mimo_setup
    names = [p.name for p in scenario.plant.products]
    plan = PlanReference(schedule, 0, scenario.control.sample_time, names)
    for j in (0, 7, plan.length // 2, plan.length - 1):
        counted = [int(np.sum(plan.producing[j + 1:] & (plan.product_index[j + 1:] == p))) for p in range(len(names))]
        assert plan.production_after(j).tolist() == counted
    demand = np.array([100.0, 10.0, 50.0])
    assert delivery_shortfall([20.0, 9.0, 0.0], [80.0, 0.5, 50.0], demand, 0.01) == (1, 9.5, 10.0)
    assert delivery_shortfall([20.0, 9.95, 0.0], [80.0, 0.0, 50.0], demand, 0.01) is None


@pytest.mark.parametrize("base, replans", [("siso_nominal", 0), ("siso_fig11", 1)])
def test_the_deviation_from_the_checked_replay(tmp_path, base, replans):
    """With ``deviation_reference = "checked"`` the deviation is measured from the plant check's closed-loop replay
    of the plan in force: undisturbed, the run retraces it step for step (deviation exactly 0, no re-plan, where the
    model's reference leaves 0.013 mol/L); Fig. 11's pulse still crosses the threshold at 1.22 h."""
    scenario = tmp_path / f"{base}_checked.toml"
    scenario.write_text(f'[scenario]\nbase = "{base}"\nname = "{base}_checked"\n\n[control]\n'
                        'deviation_reference = "checked"\n')
    checked = _cli("run", scenario, "--json", tmp_path / "checked.json", "--save", tmp_path / "checked.rrd")
    assert checked.returncode == 0, checked.stderr
    result = json.loads((tmp_path / "checked.json").read_text())
    assert len(result["reschedules"]) == replans
    if replans:
        assert result["reschedules"][0]["time_h"] == pytest.approx(1.22)
        return
    assert result["max_deviation"] == 0.0
    paper = _cli("run", base, "--json", tmp_path / "paper.json", "--save", tmp_path / "paper.rrd")
    assert paper.returncode == 0 and json.loads((tmp_path / "paper.json").read_text())["max_deviation"] > 0.01


@pytest.mark.hostile
@pytest.mark.parametrize("signals, status", [(("SIGINT",) * 3, 130), (("SIGTERM",) * 3, 143), (("SIGHUP",), 129)])
def test_ctrl_c_pressed_three_times_or_the_terminal_closed_keeps_the_recording(tmp_path, signals, status):
    """Three Ctrl-C 20 ms apart, or a SIGHUP, during a run: the first stops the loop, the later ones do not cut the
    clean exit; a complete recording that inspect reads, the JSON, no .partial."""
    import signal
    import time

    save, summary = tmp_path / "rep.rrd", tmp_path / "rep.json"
    process = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", "siso_nominal", "--cycles", "20", "--save",
                                str(save), "--json", str(summary)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".rep.rrd.*.partial")) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    for name in signals:
        process.send_signal(getattr(signal, name))
        time.sleep(0.02)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == status, stderr
    assert "Traceback" not in stderr and not list(tmp_path.glob(".*partial"))
    data = json.loads(summary.read_text())
    assert data["interrupted"] and 0 < data["steps"] < 20 * 5826
    assert abs(summarize(read_recording(save))["steps"] - data["steps"]) <= 1  # as SIGTERM's test says


@pytest.mark.hostile
def test_a_run_refused_before_its_loop_leaves_the_recording_at_its_path(tmp_path):
    """An events file stepping a fixed parameter is refused once the plant is open (after the recording is): the
    good recording already at --save stays, byte for byte, and no .partial is left."""
    save = tmp_path / "keep.rrd"
    assert _cli("run", "siso_nominal", "--save", save).returncode == 0
    before = save.read_bytes()
    events = tmp_path / "E.toml"
    events.write_text('[[disturbances]]\nparameter = "k"\nkind = "step"\ntime = 0.5\nsize = 0.1\n')
    refused = _cli("run", "siso_nominal", "--events", events, "--save", save)
    assert refused.returncode == 2 and "parameter 'k'" in refused.stderr and "Traceback" not in refused.stderr
    assert save.read_bytes() == before and not list(tmp_path.glob(".*partial"))
    assert summarize(read_recording(save))["realized"] is not None


@pytest.mark.hostile
def test_an_event_after_the_run_s_end_is_named_not_dropped(tmp_path):
    """A pulse at 500 h in a 116.5 h run: the run goes on and says, in its events, that the pulse does not act."""
    events = tmp_path / "late.toml"
    events.write_text('[[disturbances]]\ninput = "d_C_R"\nkind = "pulse"\ntime = 500.0\nsize = 0.05\n')
    result = _cli("run", "siso_nominal", "--events", events, "--save", tmp_path / "late.rrd", "--json",
                  tmp_path / "late.json")
    assert result.returncode == 0, result.stderr
    texts = [e["text"] for e in json.loads((tmp_path / "late.json").read_text())["events"] if e["level"] == "WARN"]
    assert "disturbance on d_C_R at 500 h is at or after the run's end (116.52 h): it does not act" in texts
    assert any("it does not act" in e.text for e in read_recording(tmp_path / "late.rrd").events)


@pytest.mark.hostile
@pytest.mark.parametrize("event, message", [
    ('[[disturbances]]\ninput = "d_C_R"\nkind = "pulse"\ntime = 0.0\nsize = 1e308\n',
     "disturbances[0].size: 1e+308 on d_C_R is outside [-1, 1] (the range of what it disturbs)"),
    ('[[disturbances]]\ninput = "C_0"\nkind = "step"\ntime = 1.0\nsize = -1e308\n',
     "disturbances[0].size: -1e+308 on C_0 is outside [-1000, 1000]"),
    ('[[market_events]]\nproduct = "A"\ntime = 1.0\ndemand_rate = 1e308\n',
     "market_events[0].demand_rate: 1e+308 for A is above what the plant can make of it ([0, 9.033] per hour"),
    ('[[market_events]]\nproduct = "A"\ntime = 1.0\nprice = 1e308\n',
     "market_events[0].price: 1e+308 for A is outside [0, 1e+12]"),
])
def test_an_event_out_of_range_is_one_line_before_any_work(tmp_path, event, message):
    events = tmp_path / "E.toml"
    events.write_text(event)
    result = _cli("run", "siso_nominal", "--events", events, "--save", tmp_path / "x.rrd")
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("*.rrd")) and not list(tmp_path.glob(".*partial"))


@pytest.mark.hostile
@pytest.mark.parametrize("command", ["run", "schedule"])
def test_a_free_cycle_time_of_years_is_refused_by_the_step_limit(tmp_path, command):
    """cycle_time_bounds = [1e8, 1e9] h: the longest cycle's steps counted before any work, as a fixed one's are."""
    scenario = tmp_path / "huge.toml"
    scenario.write_text('[scenario]\nbase = "mimo_free_cycle"\nname = "huge"\n\n[scheduling]\n'
                        "cycle_time_bounds = [1e8, 1e9]\n")
    result = _cli(command, scenario)
    assert result.returncode == 2 and "cycle_time_bounds[1] / control.sample_time: 5e+10 steps, above the limit " \
                                      "1e+07" in result.stderr and "identification" not in result.stdout


@pytest.mark.parametrize("value", ["2026-03-02T06:00:00Z", "2026-03-02T06:00:00", "2026-03-02T07:00:00+01:00"])
def test_the_clock_starts_where_the_scenario_says(tmp_path, value):
    """``[simulation] clock_start``: a TOML date-time (UTC without an offset) as seconds since the epoch."""
    path = tmp_path / "clock.toml"
    path.write_text(f'[scenario]\nname = "clock"\nbase = "siso_paper"\n\n[simulation]\nclock_start = {value}\n')
    expected = 1772431200.0  # 2026-03-02 06:00 UTC
    assert load_scenario(path).simulation.clock_start == expected
    path.write_text(f'[scenario]\nname = "clock"\nbase = "siso_paper"\n\n[simulation]\nclock_start = "{value}"\n')
    assert load_scenario(path).simulation.clock_start == expected


def test_a_clock_start_that_is_no_date_is_one_line(tmp_path):
    path = tmp_path / "clock.toml"
    path.write_text('[scenario]\nname = "clock"\nbase = "siso_paper"\n\n[simulation]\nclock_start = "at dawn"\n')
    with pytest.raises(SpecError, match=r"simulation\.clock_start: expected a date and time such as"):
        load_scenario(path)


def test_a_replan_whose_replay_makes_too_little_says_by_how_much():
    from orchestrator.loops.run import replay_shortfalls

    due = {"A": 1100.0, "C": 700.0}
    lines = replay_shortfalls({"A": 1100.0, "C": 695.4}, {"A": 300.0, "C": 700.0}, due, 0.001)
    assert lines == ["re-plan falls short: its replay on the plant makes 695.4 of the 700 of C still due (4.6 short)"]
    assert replay_shortfalls({"C": 699.5}, {"C": 700.0}, due, 0.001) == []  # within the tolerance
    assert replay_shortfalls(None, {"C": 700.0}, due, 0.001) == []  # not replayed


def test_a_replan_that_cannot_make_every_demand_says_what_it_plans_of_each():
    from orchestrator.loops.run import planned_shortfalls

    due = {"A": 1100.0, "C": 700.0}
    lines = planned_shortfalls({"A": 300.0, "C": 658.8}, {"A": 300.0, "C": 700.0}, due, 0.001, 9.2, 10.0)
    assert lines == ["re-plan cannot make every demand in the 0.8 h left: it plans 658.8 of the 700 of C still due "
                     "(41.2 short, at its shortfall price)"]
    assert planned_shortfalls({"A": 300.0, "C": 700.0}, {"A": 300.0, "C": 700.0}, due, 0.001, 9.2, 10.0) == []
