"""What the loop believes it made: the on-spec account of an estimated run, revised as late results arrive.

With ``[measurements]`` the loop cannot see the plant's state, so the amounts its triggers and
re-plans work from are its own account: step k counts G_p h of the slot's product p when the
estimate of x(t_k+1) is in p's band.  A late result (an analyzer's sample arriving its dead time
after it was taken) makes the filter estimate again every step from the sample's time
(:meth:`solvers.estimation.PiecewiseKalman.correct`); the account of those steps is judged again
on the new estimates (:meth:`BelievedAccount.revise`, the estimates the filter's smoother gives
over the longest dead time plus its instrument's period), so that material found off spec an hour
later is taken off the account (and material found on spec put on it) at the step the result
arrives.

A result outside the band of the product being made condemns the steps it speaks for (those since
the instrument's sample before it), as a quality lab holds the material made since the last good
sample: between two samples the estimate leans on the model, which an upset nobody measures has
made wrong, so the smoother alone puts a persistent upset's start just before the sample that
shows it (on the MIMO case a feed upset 0.2 h before a C_b sample is found 0.02 h of it).
Condemned steps stay off the account.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BelievedAccount", "AccountChange"]


@dataclass(frozen=True)
class AccountChange:
    """One product's account moved by a revision."""

    product: int
    """The product's index."""
    amount: float
    """How much the revision added (negative: found off spec)."""
    first_row: int
    """The earliest step whose judgement changed."""
    last_row: int
    """The latest step whose judgement changed."""


class BelievedAccount:
    """Per product, the cycle's on-spec amount as the loop judges it from its best estimate now.

    Parameters
    ----------
    n_steps : int
        The run's steps (one credit kept per step).
    n_products : int
    """

    def __init__(self, n_steps: int, n_products: int):
        self.amounts = np.zeros(n_products)
        """The cycle's amount per product as the loop believes it now."""
        self._credit = np.zeros(n_steps)
        self._rate = np.zeros(n_steps)
        self._product = np.zeros(n_steps, int)
        self._condemned = np.zeros(n_steps, bool)
        self.cycle_start = 0
        """The first step of the cycle the account is of (earlier steps are no longer revised)."""

    def new_cycle(self, row: int) -> None:
        """A new cycle from step `row`: the account starts at zero."""
        self.amounts[:] = 0.0
        self.cycle_start = row

    def credit(self, row: int, product: int, rate: float, in_band: bool) -> None:
        """Step `row` belongs to `product` (its G_p h is `rate`): credited when the estimate is `in_band`."""
        self._product[row], self._rate[row] = product, rate
        self._credit[row] = rate if in_band else 0.0
        self.amounts[product] += self._credit[row]

    def product(self, row: int) -> int:
        """The product step `row` belongs to."""
        return int(self._product[row])

    def condemn(self, row: int) -> None:
        """Step `row` was found off spec by a result (no later estimate puts it back; :meth:`revise` applies it)."""
        self._condemned[row] = True

    def products(self, rows: slice) -> np.ndarray:
        """The products steps `rows` belong to (a view)."""
        return self._product[rows]

    def revise(self, first: int, judged: np.ndarray) -> list[AccountChange]:
        """Judge the steps `first`, `first` + 1, ... again: `judged` per step 1 (its new estimate is in its product's
        band), 0 (out of it) or -1 (too near the edge to change the judgement made at the step); a condemned step is
        off spec whatever it says.  Returns what changed, per product (steps before the cycle's start are left
        alone)."""
        skip = max(self.cycle_start - first, 0)
        rows = slice(first + skip, first + len(judged))
        judged = np.asarray(judged)[skip:]
        credit, rate, product = self._credit[rows], self._rate[rows], self._product[rows]
        new = np.where(self._condemned[rows], 0.0, np.where(judged == 1, rate, np.where(judged == 0, 0.0, credit)))
        delta = new - credit
        moved = np.flatnonzero(delta)
        if not moved.size:
            return []
        np.add.at(self.amounts, product[moved], delta[moved])
        credit[:] = new
        changes = []
        for p in np.unique(product[moved]):
            mine = moved[product[moved] == p]
            amount = float(delta[mine].sum())
            if amount:
                changes.append(AccountChange(int(p), amount, rows.start + int(mine[0]), rows.start + int(mine[-1])))
        return changes
