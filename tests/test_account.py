"""The loop's own account of what it made (orchestrator.loops.account) and the run that revises it as late results
arrive: the account's arithmetic, and the instrumented MIMO case with a feed upset nobody measures, judged from the
recording (the FMU's true state against each grade's band)."""

import json

import numpy as np
import pytest

from orchestrator.loops.account import AccountChange, BelievedAccount
from viz.inspect import read_recording, realized_from_recording

from cli_runs import orchestrator_cli


def test_the_account_credits_revises_and_condemns_step_by_step():
    account = BelievedAccount(n_steps=10, n_products=2)
    for row in range(6):
        account.credit(row, row // 3, 2.0, in_band=row != 1)  # product 0 on rows 0-2, product 1 on rows 3-5
    np.testing.assert_allclose(account.amounts, [4.0, 6.0])
    np.testing.assert_array_equal(account.products(slice(2, 5)), [0, 1, 1])
    changes = account.revise(0, np.array([1, 1, -1, 1, 0, 0]))  # row 1 back on, 2 left as judged, 4 and 5 off
    assert changes == [AccountChange(0, 2.0, 1, 1), AccountChange(1, -4.0, 4, 5)]
    np.testing.assert_allclose(account.amounts, [6.0, 2.0])
    account.condemn(0)  # found off spec by a result: no estimate puts it back
    assert account.revise(0, np.ones(6)) == [AccountChange(0, -2.0, 0, 0), AccountChange(1, 4.0, 4, 5)]
    np.testing.assert_allclose(account.amounts, [4.0, 6.0])
    assert account.revise(2, np.ones(4)) == []  # nothing new
    account.new_cycle(6)
    assert account.revise(0, np.zeros(7)) == []  # the last cycle is closed
    assert np.all(account.amounts == 0.0)


UPSET = ('[scenario]\nname = "late_upset"\nbase = "mimo_analyzer"\n\n'
         '[[disturbances]]\ninput = "C_a0"\nkind = "step"\ntime = 1.0\nsize = -0.2\n')


def test_a_late_result_finds_the_lost_material_and_the_re_plan_makes_it_up(tmp_path):
    """C_a0 5 % low from 1 h, nobody measures it; C_b from the analyzer 0.4 h late.  The result of the 1.2 h sample
    (at 1.6 h) takes C's last 0.2 h off the loop's account (an event says so, with the times), the delivery
    trigger re-plans from the revised account, and the plant makes every demand on spec (judged on the FMU's true
    state from the recording; before the account was revised, C ended at 83.7 %)."""
    (tmp_path / "upset.toml").write_text(UPSET)
    done = orchestrator_cli("run", tmp_path / "upset.toml", "--save", tmp_path / "upset.rrd", "--json",
                            tmp_path / "upset.json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    recording = read_recording(tmp_path / "upset.rrd")
    realized = realized_from_recording(recording)
    assert realized.worst_delivery >= 0.995, realized
    # the rows recorded when a revision's event is logged are complete: the recording tells what the run did
    assert realized.profit == pytest.approx(json.loads((tmp_path / "upset.json").read_text())["realized"]["profit"])
    texts = [(round(e.time, 6), e.text) for e in recording.events]
    found = [(t, text) for t, text in texts if text.startswith("C: ") and "found off spec by the C_b" in text]
    assert found and found[0][0] == 1.6 and "(made 1-1.2 h)" in found[0][1], found
    assert any(t == 1.6 and text.startswith("reschedule (delivery: C projected") for t, text in texts), texts
    believed = recording.series["delivery/C/believed"]
    plant = recording.series["delivery/C/on_spec"]
    before = believed.value[np.searchsorted(believed.time_h, 1.58)]
    after = believed.value[np.searchsorted(believed.time_h, 1.6)]
    assert before - after > 0.15  # the drop the viewer shows when the result arrives
    assert before > plant.value[np.searchsorted(plant.time_h, 1.58)] + 0.15  # it had believed more than was made
