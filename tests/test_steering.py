"""An operator's commands during a live run: parsed into the events a scenario holds, checked, one line when bad."""

import io

import pytest

from orchestrator.errors import UserError
from orchestrator.app.live import Pacer
from orchestrator.config.scenario import Disturbance, MarketEvent, RunEvents
from orchestrator.app.steering import Steering, parse_command


@pytest.mark.hostile
@pytest.mark.parametrize("line, message", [
    ("", "empty command; type help"),
    ("pulse d_X 0.1",
     "pulse: 'd_X' is not a disturbance or feed input of plant mimo_cstr (d_C_b, d_T_l, C_a0, T_l0, T_c0)"),
    ("pulse F 0.1", "pulse: 'F' is not a disturbance or feed input"),
    ("pulse d_C_b 0", "pulse: expected a number other than 0, got '0'"),
    ("step T_l0 nan", "step: expected a number other than 0, got 'nan'"),
    ("demand Z 3", "demand: 'Z' is not a product of plant mimo_cstr (A, B, C)"),
    ("demand B -1", "demand: expected a number >= 0, got '-1'"),
    ("price B 2 3", "price: expected 'price PRODUCT PRICE', got 3 argument(s)"),
    ("speed 0", "speed '0': expected simulated hours per wall second in [0.001, 1e+06]"),
    ("speed 1e-308", "speed '1e-308': expected simulated hours per wall second in [0.001, 1e+06]"),
    ("replan now", "replan: expected 'replan', got 1 argument(s)"),
    ("pulse d_C_b 1e308", "pulse: 1e+308 on d_C_b is outside [-"),
    ("price A 1e308", "price: 1e+308 for A is outside [0, 1e+12]"),
])
def test_bad_commands_are_one_line(mimo_spec, line, message):
    with pytest.raises(UserError) as error:
        parse_command(line, mimo_spec)
    assert str(error.value) == message or str(error.value).startswith(message), str(error.value)


def test_commands_are_the_scenario_events_and_pace_commands_act_at_once(mimo_spec):
    pacer = Pacer(speed=2.0, sample_time=0.02)
    out, err = io.StringIO(), io.StringIO()
    lines = ["pulse d_C_b 0.05\n", "speed 4\n", "bad\n", "demand B 130\n", "price A 7.5\n", "step T_l0 -2\n",
             "replan\n",
             "pause\n", "help\n", "resume\n"]
    steering = Steering(mimo_spec, pacer, stream=lines, out=out, err=err).start()
    steering.join(timeout=10)
    taken = steering.take()
    assert [c.text for c in taken] == ["pulse d_C_b 0.05", "speed 4", "demand B 130", "price A 7.5", "step T_l0 -2",
                                       "replan", "pause", "resume"]
    assert pacer.speed == 4.0 and not pacer.paused and not steering.waiting
    assert err.getvalue().count("\n") == 1 and "command 'bad': unknown" in err.getvalue()
    assert "pulse INPUT SIZE" in out.getvalue()
    events = sum((c.events(1.5) for c in taken), RunEvents())
    assert events.disturbances == (Disturbance("d_C_b", 1.5, 0.05, kind="pulse"),
                                   Disturbance("T_l0", 1.5, -2.0, kind="step"))
    assert events.market_events == (MarketEvent(1.5, "B", demand_rate=130.0), MarketEvent(1.5, "A", price=7.5))
    assert events.replans == (1.5,)
    unpaced = io.StringIO()
    Steering(mimo_spec, None, stream=["pause\n"], out=io.StringIO(), err=unpaced).start().join(timeout=10)
    assert "pause: the run is unpaced (--speed max)" in unpaced.getvalue()


@pytest.mark.hostile
def test_a_pause_then_a_closed_standard_input_resumes_and_says_so(mimo_spec):
    """No command can come after the stream ends: the pause is lifted, in the output and in the run's events."""
    pacer = Pacer(speed=2.0, sample_time=0.02)
    out, err = io.StringIO(), io.StringIO()
    steering = Steering(mimo_spec, pacer, stream=["pause\n"], out=out, err=err).start()
    steering.join(timeout=10)
    assert not pacer.paused and "standard input closed while paused; resumed" in out.getvalue()
    assert [c.text for c in steering.take()] == ["pause", "resume"]


@pytest.mark.hostile
def test_a_demand_above_what_the_plant_can_make_is_refused_with_its_range(mimo_spec):
    from orchestrator import load_scenario

    economics = load_scenario("mimo_paper").products
    with pytest.raises(UserError, match=r"demand_rate: 1e\+308 for A is above what the plant can make of it "
                                        r"\(\[0, 1829\] per hour: its production rate\)"):
        parse_command("demand A 1e308", mimo_spec, economics)
    assert parse_command("demand A 1000", mimo_spec, economics).value == 1000.0


