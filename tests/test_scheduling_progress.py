"""A solve's progress as the display reads it: HiGHS reports its incumbent, bound and gap while it works, the pair
MILPs report each pair done, and each kind has its one line."""

import numpy as np

from orchestrator.app.render import progress_text
from solvers.scheduling import MILPSettings
from solvers.scheduling.highs import run_highs
from solvers.scheduling.linear import INF, LinearModel
from solvers.scheduling.progress import BonminProgress, MipProgress, TransitionProgress


def test_highs_reports_improving_solutions_while_it_works():
    """A knapsack of 40 binaries: every report is a MipProgress whose bound is at least its incumbent."""
    rng = np.random.default_rng(1)
    lm = LinearModel()
    x = lm.binaries(40)
    weights, values = rng.uniform(1, 10, 40), rng.uniform(1, 10, 40)
    lm.row(x, weights, -INF, weights.sum() / 3, "capacity")
    reports = []
    run = run_highs(lm, values, MILPSettings(mip_gap=0.0), progress=reports.append)
    assert reports and all(isinstance(r, MipProgress) for r in reports)
    assert all(r.bound >= r.objective - 1e-9 for r in reports) and run.objective >= reports[-1].objective - 1e-9


def test_each_kind_of_progress_has_its_line():
    assert progress_text(TransitionProgress(3, 6, ("A", "B"), 1.25)) == "transitions 3/6 (A -> B), 1.2 s"
    assert progress_text(BonminProgress(12.4)) == "Bonmin branch and bound, 12 s"
    assert progress_text(MipProgress(2.0, 10.5, 11.0, 0.05, 7)) == ("HiGHS 2.0 s: profit 10.5, bound 11, gap 5.00 %")
