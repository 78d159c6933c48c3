"""The pair MILP: an unreachable transition names the state and the distance."""

import dataclasses
import re


from solvers.scheduling import (MILPSettings, TransitionGrid)


def test_an_unreachable_transition_says_which_state_stays_how_far_from_the_band(mimo_paper_case):
    """On a grid of one 0.02 h step no transition of the MIMO plant (35 s to hours) reaches its band: the pair's status
    names the time the model's reachable sets need (a lower bound on the planned transition), the state and its
    distance, and the schedule's failure names every pair."""
    from solvers.scheduling.decomposition import plan_transition

    _, model, problem = mimo_paper_case
    short = dataclasses.replace(problem, grid=TransitionGrid(0.02, 1, 0.02))
    result = plan_transition(short, model, MILPSettings(), 0, 2)
    assert result.x is None and result.status.startswith("Unreachable: ")
    found = re.search(r"cannot end in C's band within max_transition_time 0.02 h \(the model's reachable states first "
                      r"meet it at ([0-9.]+) h; (C_b|T_l) stays [0-9.e+-]+ outside the band\)", result.status)
    assert found, result.status
    planned = plan_transition(problem, model, MILPSettings(), 0, 2)  # on the scenario's own grid
    assert float(found.group(1)) <= planned.transition_time + 1e-9  # a lower bound, as the message says


