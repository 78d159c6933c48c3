"""A schedule placed on the run's step grid: what the inner loop tracks at every step.

Used by the run of both loops and by the plant check, so that the check replays exactly the
references the run will track.
"""

from __future__ import annotations

import numpy as np

from solvers.scheduling import Schedule

__all__ = ["PlanReference"]


class PlanReference:
    """The references of `schedule` from run step `first` on (step j of the plan is run step first + j).

    Parameters
    ----------
    schedule : Schedule
        The plan (its :meth:`~solvers.scheduling.Schedule.references` on the grid `sample_time`).
    first : int
        Run step at which the plan starts.
    sample_time : float
        Control step.
    product_names : list of str
        The plant's products (``product_index`` indexes them).
    """

    def __init__(self, schedule: Schedule, first: int, sample_time: float, product_names: list[str]):
        self.schedule = schedule
        self.first = first
        refs = schedule.references(sample_time)
        self.x_ref, self.u_ref = refs.x_ref, refs.u_ref
        checked = schedule.checked_x
        self.x_checked = checked if checked is not None and len(checked) == len(refs.time) else None
        """The plant's states after every plan step in the plant check's replay (None: not replayed)."""
        self.slot, self.producing = refs.slot, refs.producing
        self.product_index = np.array([product_names.index(schedule.slots[s].product) for s in refs.slot], dtype=int)
        self.length = len(refs.time)
        # first plan step of the next slot, per step (the window of a production step ends there)
        starts = np.flatnonzero(np.r_[True, refs.slot[1:] != refs.slot[:-1]])
        following = np.r_[starts[1:], self.length]
        self._slot_end = following[np.searchsorted(starts, np.arange(self.length), side="right") - 1]
        # per product, the plan's production steps after step j (a suffix count)
        producing_of = np.zeros((len(product_names), self.length + 1))
        producing_of[self.product_index[self.producing], np.flatnonzero(self.producing)] = 1.0
        self._production_after = np.cumsum(producing_of[:, ::-1], axis=1)[:, ::-1][:, 1:]

    def production_after(self, j: int) -> np.ndarray:
        """Per product, the steps the plan calls production after plan step `j` (to the plan's end)."""
        return self._production_after[:, min(j, self.length - 1)]

    def at(self, step: int, horizon: int) -> tuple[int, np.ndarray]:
        """Plan step j of run step `step` and the state reference over the next `horizon` steps.

        While the plan calls the step production, the window ends with the slot (the MPC does
        not leave the band early to anticipate the next transition, which starts, as in the
        plan, from the product's steady state at the slot's end).
        """
        j = min(step - self.first, self.length - 1)
        end = min(j + 1 + horizon, self.length)
        if self.producing[j]:
            end = min(end, self._slot_end[j] + 1)
        window = self.x_ref[j + 1:end] if j + 1 < end else self.x_ref[min(j + 1, self.length - 1)][None]
        return j, window
