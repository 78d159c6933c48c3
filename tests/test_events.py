"""A run's events read back: an events file exactly as written, a bad field named."""

import pytest

from orchestrator.config.scenario import Disturbance, MarketEvent, RunEvents, load_run_events
from plant_models import SpecError

from campaign_cases import siso_scenario


def test_an_events_file_reads_back_exactly_and_a_bad_one_names_the_field(tmp_path, mimo_spec):
    events = RunEvents(disturbances=(Disturbance("d_C_b", 0.1 + 0.2, -1 / 3), Disturbance("k", 2.0, 0.1, kind="step",
                                                                                           parameter=True),
                                     Disturbance("d_T_l", 1.0, 0.5, kind="random", duration=2.0, seed=4)),
                       market_events=(MarketEvent(3.14, "C", price=1e-7, demand_rate=2.5),), replans=(7.77,))
    path = tmp_path / "run.events.toml"
    path.write_text(events.to_toml("a header\nof two lines"))
    assert load_run_events(path, mimo_spec) == events
    path.write_text("[[replans]]\ntime = -1.0\n")
    with pytest.raises(SpecError, match=r"run.events.toml: replans\[0\].time"):
        load_run_events(path, mimo_spec)
    path.write_text("[[replan]]\ntime = 1.0\n")
    with pytest.raises(SpecError, match="replan"):
        load_run_events(path, mimo_spec)


def test_random_disturbance_needs_a_positive_size(tmp_path):
    extra = '\n[[disturbances]]\ninput = "d_C_R"\ntime = 0.0\nsize = -0.01\nkind = "random"\n'
    with pytest.raises(SpecError, match="size: expected a number > 0"):
        siso_scenario(tmp_path, extra)


