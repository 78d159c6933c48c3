"""The threshold study: disturbance magnitudes and times swept on the SISO case, each case run on the
FMU with the MPC alone and with checked re-plans, judged on realized delivery and profit (the
paper chooses 0.08 mol/L from 0.05-0.09)."""

from __future__ import annotations

from pathlib import Path

from orchestrator.app.sweep import run_sweep
from orchestrator.config.sweep import Axis, SweepSpec
from solvers.errors import SolverFailure

from .tables import row

__all__ = ["threshold_study", "rescheduling_helps", "DELIVERY_TOLERANCE"]

#: Undelivered share of a product's cycle demand below which the demand counts as met (as `run` re-plans).
DELIVERY_TOLERANCE = 0.01


def rescheduling_helps(outcome: dict) -> bool:
    """Whether the re-planned run did better: demand first (constraint 11 is hard), then realized profit.

    A run delivers its cycle when no product misses more than `DELIVERY_TOLERANCE` of its demand.
    The re-planned run wins when it delivers more of the worst-served product's demand (by more
    than the tolerance), or delivers as much and makes more profit.
    """
    mpc, replanned = outcome["mpc_only_undelivered"], outcome["rescheduled_undelivered"]
    if max(mpc, replanned) > DELIVERY_TOLERANCE and abs(mpc - replanned) > DELIVERY_TOLERANCE:
        return replanned < mpc
    return outcome["rescheduled"] > outcome["mpc_only"]


def threshold_study(out: Path, quick: bool, workers: int = 2, cache_dir: Path | None = None) -> dict:
    """Disturbance magnitudes and times swept on the SISO case (paper: 0.05-0.09, 0.08 chosen).

    Each case runs one cycle twice on the FMU: the MPC alone (no rescheduling), and with a
    re-plan (checked on the plant) as soon as the disturbance is seen.  Rescheduling helps when
    the re-planned run delivers more of the cycle's demands on spec, or as much at a higher
    realized profit (:func:`solvers.scheduling.realized_accounting`: on-spec production sold,
    every input applied paid; see `rescheduling_helps`).  The suggested threshold is the smallest
    magnitude at which rescheduling helps in at least half of the cases.  The runs are a sweep
    (:mod:`orchestrator.app.sweep`, on a local Dask cluster), its rows in ``OUT/threshold_sweep``.
    """
    import shutil

    sizes = (-0.09, 0.09) if quick else (-0.09, -0.06, -0.03, -0.01, 0.01, 0.03, 0.06, 0.09)
    times = (1.2,) if quick else (0.7, 1.2, 2.6)
    modes = tuple((size, threshold, policy) for size in sizes
                  for threshold, policy in ((1e9, "none"), (0.8 * abs(size), "threshold")))
    spec = SweepSpec(name="threshold", base="siso_paper",
                     grid=(Axis(("disturbances[0].size", "control.threshold", "scheduling.replan"), modes),
                           Axis(("disturbances[0].time",), tuple((t,) for t in times))))
    folder = out / "threshold_sweep"
    shutil.rmtree(folder, ignore_errors=True)  # a report is computed anew
    rows = run_sweep(spec, folder, workers=workers, cache_dir=cache_dir).rows
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        raise SolverFailure(f"threshold study: case {failed[0]['index']} failed: {failed[0]['error']}", "failed")
    outcomes = [_threshold_outcome(rows, size, at) for size in sizes for at in times]
    share = {}
    for magnitude in sorted({abs(s) for s in sizes}):
        mine = [o for o in outcomes if abs(o["size"]) == magnitude]
        share[magnitude] = sum(o["rescheduling_helps"] for o in mine) / len(mine)
    helping = [m for m, fraction in share.items() if fraction >= 0.5]
    suggested = min(helping) if helping else None
    table = [row(f"disturbance magnitude {m:g} mol/L: share of cases where rescheduling helps", None, f,
                  "paper: below 0.05 rarely, above 0.09 usually") for m, f in share.items()]
    table += [row(f"{o['size']:+g} mol/L at {o['time_h']:g} h: profit ($/h) MPC only / rescheduled", None,
                   f"{o['mpc_only']:.0f} / {o['rescheduled']:.0f}",
                   f"undelivered (MPC only / rescheduled): {o['mpc_only_shortfall'] or 'none'} / "
                   f"{o['rescheduled_shortfall'] or 'none'}; worst product "
                   f"{o['mpc_only_undelivered']:.1%} / {o['rescheduled_undelivered']:.1%}; "
                   f"{'rescheduling helps' if o['rescheduling_helps'] else 'MPC alone is better'}")
              for o in outcomes]
    table.append(row("suggested threshold (mol/L)", 0.08, suggested if suggested is not None else "none",
                      "smallest magnitude where rescheduling helps (demand first, then profit) in at least half of "
                      "the cases"))
    return {"title": "Threshold study (SISO)", "rows": table, "figures": [],
            "numbers": {"cases": outcomes, "share": share, "sweep": str(folder)}}


def _threshold_outcome(rows: list[dict], size: float, at: float) -> dict:
    """The MPC-only and the re-planned run of one (magnitude, time), from the sweep's rows."""
    out = {"size": size, "time_h": at}
    for case in rows:
        if case["disturbances[0].size"] == size and case["disturbances[0].time"] == at:
            label = "mpc_only" if case["control.threshold"] >= 1e8 else "rescheduled"
            out[label] = case["realized_profit"]
            out[label + "_reschedules"] = case["reschedules"]
            out[label + "_undelivered"] = 1.0 - case["worst_delivery"]
            out[label + "_shortfall"] = case["shortfall"] or ""
    out["rescheduling_helps"] = rescheduling_helps(out)
    return out
