"""The re-planning policy study at scale (:mod:`studies.policy_study`): 63 draws in each of its four families on
the paper's plants read exactly and 16 in each of its two instrumented families, under the four policies, 1,136
one-cycle cases on the FMU on 2 local workers (target: 20 minutes).

Reported: the wall time (and per case), the per-policy table, and the same table per family, and the share of
the optimum captured (:func:`studies.policy_study.optimum_share`: the MILP's plan against the original MINLP's,
both realized on the plant, undisturbed and on 8 draws of SISO and MIMO C_b); the rows stay
in ``results/policy_study/`` (resumable: a second run reuses the finished cases, so delete the folder to
time it again).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from studies.policy_study import optimum_share, policy_study

DRAWS = 63
#: Draws of each instrumented family (the loop works from the estimate; docs/estimation.md, "Late results").
INSTRUMENTED_DRAWS = 16
OUT = Path("results") / "policy_study"


def run() -> dict:
    started = time.perf_counter()
    study = policy_study(OUT, {**{family: DRAWS for family in ("siso", "mimo_c_b", "mimo_t_l", "mimo_market")},
                               **{family: INSTRUMENTED_DRAWS for family in ("analyzer_feed", "analyzer_pulse")}})
    wall = time.perf_counter() - started
    share = optimum_share(8)
    return {"cases": len(study["rows"]), "wall_s": wall, "sweeps_wall_s": study["wall_s"],
            "per_case_s": wall / len(study["rows"]), "target_s": 1200.0, "table": study["table"],
            "figure": study["figure"], "optimum_share": share,
            "optimum_share_summary": {family: {"undisturbed": next(r["share"] for r in share if r["family"] == family
                                                                   and r["case"] == "undisturbed"),
                                               "disturbed_mean": float(np.mean([r["share"] for r in share if
                                                                                r["family"] == family and
                                                                                r["case"] != "undisturbed"]))}
                                      for family in ("siso", "mimo_c_b")}}
