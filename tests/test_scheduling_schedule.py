"""A schedule's references over the cycle, and its plan replayed on the FMU."""

import numpy as np

from orchestrator.pipeline.planning import replay_plan
from plant_models import open_plant


def test_references_cover_the_cycle(mimo_paper_case, mimo_paper_schedule):
    _, _, problem = mimo_paper_case
    h = 0.02
    refs = mimo_paper_schedule.references(h)
    assert len(refs.time) == round(problem.cycle_time / h)
    assert not refs.producing[0]
    for s, slot in enumerate(mimo_paper_schedule.slots):
        j = int(round((slot.start + slot.transition_time + 0.5 * slot.production_time) / h))
        assert refs.slot[j] == s and refs.producing[j]
        assert np.allclose(refs.x_ref[j], mimo_paper_schedule.x_ss[slot.product])
    assert np.all(refs.u_ref >= problem.u_min - 1e-9) and np.all(refs.u_ref <= problem.u_max + 1e-9)
    data = mimo_paper_schedule.to_dict(h)
    assert len(data["references"]["x_ref"]) == len(refs.time)


def test_plan_replayed_on_the_fmu_ends_every_slot_in_band(mimo_paper_case, mimo_paper_schedule):
    scenario, _, problem = mimo_paper_case
    with open_plant(scenario.plant) as plant:
        replay = replay_plan(mimo_paper_schedule, plant, scenario.control.sample_time, problem)
    assert [r.product for r in replay] == mimo_paper_schedule.sequence
    for r in replay:  # open loop: the transition ends may miss the band (PWA mismatch); production settles
        assert np.all(r.production_end_excess <= 1e-3)


