"""The plant's instruments and the state estimator in the loop (orchestrator.loops.observer, [measurements]): the
samples as the instruments take them, the default tuning, bad input, and closed loops judged from the recording."""

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.config.measurements import Instrument, MeasurementSettings
from orchestrator.loops.observer import Instruments, disturbance_times
from orchestrator.pipeline import Pipeline
from viz.inspect import estimation_summary, read_recording, realized_from_recording

from cli_runs import orchestrator_cli


def test_instruments_sample_at_their_periods_and_deliver_after_their_dead_times(mimo_spec):
    settings = MeasurementSettings(instruments=(Instrument("T_l", 0.02, 0.2), Instrument("C_b", 0.2, 0.0, 0.4)),
                                   seed=5)
    instruments = Instruments(settings, mimo_spec, 0.02)
    arrived = {k: instruments.sample(k, np.array([1.0 + k, 300.0 + k])) for k in range(41)}
    assert [k for k, a in arrived.items() if any(j == 1 for j, *_ in a)] == [20, 30, 40]  # taken 0, 10, 20
    assert (1, 10, 11.0) in arrived[30]  # exact: the state at the step it was taken
    thermometer = [value - 300.0 - k for k, a in arrived.items() for j, taken, value in a if j == 0]
    assert len(thermometer) == 41 and 0.1 < np.std(thermometer) < 0.3
    again = Instruments(settings, mimo_spec, 0.02)
    assert [again.sample(k, np.array([1.0 + k, 300.0 + k])) for k in range(41)] == list(arrived.values())  # seeded


def test_the_default_tuning_follows_the_noise_and_the_model():
    """R is the instrument's noise; the process noise the model's held-out error times h; the disturbance's random
    walk settles in the default time: 3 analyzer periods (0.6 h; its noise, 0.01 against the band's 0.05, allows
    faster), the thermometer's the floor of 20 steps."""
    scenario = load_scenario("mimo_analyzer")
    pipeline = Pipeline(scenario)
    pipeline.identify()
    kf = pipeline.observer().filter
    h = scenario.control.sample_time
    np.testing.assert_allclose(np.sqrt(kf.R), [0.2, 0.01])
    error = np.asarray(pipeline.model.metrics["rms"])
    np.testing.assert_allclose(np.sqrt(np.diag(kf.Q))[:2], h * error)
    taus = disturbance_times(kf.sensors, h, [2.0, 0.05])
    assert taus == pytest.approx([20 * h, 3 * 0.2])
    tau = taus[1]
    pole = np.median(np.abs(np.diagonal(kf.transition[:, :2, :2], axis1=1, axis2=2)), axis=0)
    s = kf.sensors[1]  # C_b: every 10 steps
    expected = np.sqrt(s.period * (0.01 ** 2 + (h * error[0]) ** 2)) * h / tau * (1 - pole[0])
    assert np.sqrt(kf.Q[3, 3]) == pytest.approx(expected)


def _run_recorded(tmp_path, name, text):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    done = orchestrator_cli("run", path, "--save", tmp_path / f"{name}.rrd", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    return read_recording(tmp_path / f"{name}.rrd")


def test_the_mimo_case_from_a_thermometer_and_a_late_analyzer_delivers_judged_on_the_plant(tmp_path):
    """The issue's instruments (T_l every step, 0.2 K; C_b every 0.2 h, 0.4 h late, 0.01 mol/L): every demand made
    on spec, recomputed from the FMU's true states in the recording; the recording holds the estimate and the
    samples at their times, and the estimate's error is within the bands."""
    recording = _run_recorded(tmp_path, "analyzer", '[scenario]\nname = "analyzer"\nbase = "mimo_analyzer"\n')
    realized = realized_from_recording(recording)
    assert realized.worst_delivery >= 0.995, realized
    samples = recording.series["states/C_b/measured"]
    assert np.array_equal(samples.step, np.arange(0, 501, 10)) and np.allclose(samples.time_h, samples.step * 0.02)
    assert len(recording.series["states/T_l/measured"].step) == 501
    errors = estimation_summary(recording)
    assert errors["C_b"]["rms"] < 0.5 * 0.05 and errors["T_l"]["rms"] < 0.2 * 2.0, errors
    plant, estimate = recording.series["states/C_b/plant"], recording.series["states/C_b/estimate"]
    assert not np.array_equal(plant.value, estimate.value)  # the loop worked from the estimate, not the plant


OFFSET = ('[scenario]\nname = "{name}"\nbase = "mimo_analyzer"\n\n[measurements]\ndisturbance_model = "{model}"\n\n'
          '[[disturbances]]\ninput = "C_a0"\nkind = "step"\ntime = 1.0\nsize = -0.2\n')


def test_a_persistent_feed_upset_is_removed_with_the_disturbance_model_and_not_without(tmp_path):
    """C_a0 5 % low from 1 h on: with the integrating disturbances the plant's true C_b is in B's band for the rest of
    B's long slot and every demand is made; with the model alone (disturbance_model = "none") the estimate stays in
    band while the plant does not, the analyzer's late results find it off spec, and no re-plan can make it up."""
    shares, delivered = {}, {}
    for model in ("states", "none"):
        recording = _run_recorded(tmp_path, model, OFFSET.format(name=model, model=model))
        product = recording.series["schedule/product"].value
        time_h = recording.series["states/C_b/plant"].time_h
        c_b = recording.series["states/C_b/plant"].value
        settled = (product == 1) & (time_h > 3.0)  # B, from 2 h after the upset
        shares[model] = float(np.mean(np.abs(c_b[settled] - 1.3) <= 0.05)) if np.any(settled) else 0.0
        delivered[model] = realized_from_recording(recording).worst_delivery
        if model == "states":
            assert np.count_nonzero(settled) > 200
        else:
            estimate = recording.series["states/C_b/estimate"].value[settled]
            assert np.all(np.abs(estimate - 1.3) <= 0.05)  # it believes it is in band
            assert sum("found off spec by the C_b result" in e.text for e in recording.events) >= 5
    assert shares["states"] == 1.0 and shares["none"] == 0.0, shares
    assert delivered["states"] >= 0.995 and delivered["none"] < 0.5, delivered


def test_the_compiled_cycle_controls_from_the_estimate_as_the_two_calls_do():
    """With an observer the compiled plant cycle reads the estimate in place: the same run, bit for bit."""
    pipeline = Pipeline(load_scenario("mimo_analyzer"))
    pipeline.identify()
    nominal = pipeline.plan()
    runs = []
    for compiled in (True, False):
        with pipeline.open_plant() as plant:
            runs.append(pipeline.run(plant, nominal, compiled_cycle=compiled))
    assert np.array_equal(runs[0].x, runs[1].x) and np.array_equal(runs[0].x_hat, runs[1].x_hat)
    assert np.array_equal(runs[0].u, runs[1].u) and not np.array_equal(runs[0].x, runs[0].x_hat)
