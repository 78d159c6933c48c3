"""Plain data of the integrated scheduling and control problem (paper eqs. 8-43) and its time grid.

Nothing here knows about FMUs or files: the orchestrator fills these dataclasses from a
scenario and the plant spec, and :mod:`.integrated`, :mod:`.decomposition` and :mod:`.minlp` solve them.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import SolverInputError

__all__ = ["ProductEconomics", "ProductData", "QualityBand", "InputPrice", "TransitionGrid", "SchedulingProblem",
           "MILPSettings", "row_range"]


def row_range(H: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of every row of H x over the box lo <= x <= hi (rows of boxes too: the last axis is x's)."""
    positive, negative = np.maximum(H, 0.0), np.minimum(H, 0.0)
    return lo @ positive.T + hi @ negative.T, hi @ positive.T + lo @ negative.T


@dataclass(frozen=True, kw_only=True)
class ProductEconomics:
    """A product's economics (eqs. 10-11, 40; Table 6's inventory): what a scenario sets per product."""

    production_rate: float
    """G_p: amount made per hour of production (eq. 10, W_p = G_p Theta_p)."""
    demand_rate: float
    """d_p: demand per hour of cycle; the demand of a cycle is D_p = d_p T_c (eq. 11)."""
    price: float
    """P_p: price per unit amount (eq. 40)."""
    inventory_cost: float = 0.0
    """c_p of the inventory cost rate c_p (G_p - W_p / T_c) Theta_p / 2 (Table 6); 0: none."""
    shortfall_price: float | None = None
    """What a unit of demand not delivered in the cycle costs (beyond the paper); None: the price P_p."""

    @property
    def shortfall_cost(self) -> float:
        """The shortfall price in force: `shortfall_price`, or the price P_p when none is set."""
        return self.price if self.shortfall_price is None else self.shortfall_price


@dataclass(frozen=True)
class QualityBand:
    """A product's band, what its grade bounds: states within x_ss +- x_margin and quality outputs within
    y_target +- y_margin (inf: not bounded).  On the model the outputs are y ~= y_at_ss + C (x - x_ss), the
    output map's piece at the product, so that the band is linear rows in x."""

    x_margin: np.ndarray
    """Half-width per state, shape (n_x,) (inf: free)."""
    y_target: np.ndarray = field(default_factory=lambda: np.empty(0))
    """y_p: the grade's output targets, shape (n_y,)."""
    y_margin: np.ndarray = field(default_factory=lambda: np.empty(0))
    """Half-width per output, shape (n_y,) (inf: free)."""
    C: np.ndarray | None = None
    """dg/dx at the product, shape (n_y, n_x) (None without outputs)."""
    y_at_ss: np.ndarray = field(default_factory=lambda: np.empty(0))
    """g(x_ss): the outputs at the product's steady state, shape (n_y,)."""

    @property
    def margin(self) -> np.ndarray:
        """The half-widths on q = (x, y), shape (n_x + n_y,)."""
        return np.concatenate([self.x_margin, self.y_margin])

    def output_rows(self, x_ss: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The bounded outputs' rows (H, lo, hi) with lo <= H x <= hi the output band on the model."""
        bounded = np.flatnonzero(np.isfinite(self.y_margin))
        if not bounded.size:
            return np.zeros((0, len(x_ss))), np.zeros(0), np.zeros(0)
        H = self.C[bounded]
        centre = self.y_target[bounded] - self.y_at_ss[bounded] + H @ x_ss
        return H, centre - self.y_margin[bounded], centre + self.y_margin[bounded]


@dataclass(frozen=True)
class ProductData(ProductEconomics):
    """One product p: its steady state and its economics (the economics' fields are keywords)."""

    name: str
    """Product name."""
    x_ss: np.ndarray
    """Steady state x_ss,p (eq. 31)."""
    u_ss: np.ndarray
    """Steady input u_ss,p (eq. 34)."""
    makeable: bool = True
    """False for the starting point of a re-plan (a measured state, not a product: never produced)."""
    band: QualityBand | None = None
    """Its own band (per-product margins, quality outputs); None: the problem's `quality_margin` on every state."""


@dataclass(frozen=True)
class InputPrice:
    """The cost of an input (raw material, utility) per unit of input per hour (eq. 41)."""

    price: float
    """P_r or P_u: cost per unit input flow and hour."""
    label: str = "raw material"
    """Cost category it is reported under."""


@dataclass(frozen=True)
class TransitionGrid:
    """The time grid of every transition: K steps growing geometrically from the control step.

    Step k lasts ``h_k = h_0 r^k`` with r chosen so that the K steps span `max_time` (r = 1,
    a uniform grid, when K h_0 already does).  Short transitions are resolved at the control
    step; a transition of tens of hours still fits in K steps (at a relative resolution r - 1).
    A grid can instead list its step lengths (`lengths`, see :meth:`split`): the
    decomposition refines one transition's grid around the end it found.
    """

    sample_time: float
    """h_0: the control sample time, the grid's first (and shortest) step; move bounds scale
    with h_k / h_0 (eq. 26), and a split grid keeps it as their reference."""
    steps: int
    """K: number of steps of every transition."""
    max_time: float
    """The span of the K steps: the longest transition the problem can represent."""
    lengths: tuple[float, ...] | None = None
    """Explicit step lengths (None: the geometric grid)."""

    def __post_init__(self):
        if not self.sample_time > 0:
            raise SolverInputError(f"sample_time: expected a positive step, got {self.sample_time}")
        if self.steps < 1:
            raise SolverInputError(f"steps: expected at least 1 step, got {self.steps}")
        if not self.max_time >= self.sample_time:
            raise SolverInputError(f"max_time: expected at least the first step {self.sample_time:g}, got "
                                   f"{self.max_time}")
        if self.lengths is not None and (len(self.lengths) != self.steps or min(self.lengths) <= 0
                                         or not math.isclose(sum(self.lengths), self.max_time, rel_tol=1e-9)):
            raise SolverInputError(f"lengths: expected {self.steps} positive steps spanning {self.max_time:g}")

    def split(self, step: int, parts: int, last: int | None = None) -> "TransitionGrid":
        """This grid's first `last` steps (default all) with step `step` cut into `parts` equal steps."""
        h = list(self.step_lengths[: self.steps if last is None else last])
        lengths = tuple(h[:step] + [h[step] / parts] * parts + h[step + 1:])
        return TransitionGrid(self.sample_time, len(lengths), float(sum(lengths)), lengths)

    @property
    def ratio(self) -> float:
        """The growth ratio r of consecutive steps."""
        K, h0, span = self.steps, self.sample_time, self.max_time
        if K * h0 >= span:
            return 1.0
        lo, hi = 1.0, 2.0
        while h0 * (hi**K - 1) / (hi - 1) < span:
            hi *= 2
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if h0 * (mid**K - 1) / (mid - 1) < span:
                lo = mid
            else:
                hi = mid
        return hi

    @property
    def step_lengths(self) -> np.ndarray:
        """h_k, k = 0..K-1."""
        if self.lengths is not None:
            return np.array(self.lengths)
        r = self.ratio
        if r == 1.0:
            return np.full(self.steps, self.sample_time)
        return self.sample_time * r ** np.arange(self.steps)

    @property
    def times(self) -> np.ndarray:
        """t_k, k = 0..K: the grid points from the start of the transition."""
        return np.concatenate([[0.0], np.cumsum(self.step_lengths)])


#: A model whose hull encoding carries more than this many dynamics coefficients per grid step (pieces x n_x x
#: (n_x + n_u): every piece's copy of (x, u) with its n_x rows of dynamics) is large: big-M encoding and the pairs in
#: two processes by default (MILPSettings.for_model).  The paper's cases: 40 (SISO), 64 (MIMO); the four-state
#: test plants 240 (Van de Vusse, 10 pieces: hull 12 s, big-M 4 s at 2 % less profit) and 300 (polymer); the hull
#: took 37 s for the Van de Vusse plant at 24 pieces (576) and 111 s for two CSTRs in series at 36 pieces (1,728),
#: big-M 5 and 7 s (docs/scheduling.md).
LARGE_HULL_SIZE = 300


def hull_size(model) -> int:
    """The hull encoding's dynamics coefficients per grid step: pieces x n_x x (n_x + n_u)."""
    return int(model.n_pieces * model.n_outputs * model.n_inputs)


@dataclass(frozen=True)
class MILPSettings:
    """How the integrated MILP is encoded and solved."""

    encoding: str = "auto"
    """PWA piece selection (eqs. 19-23): ``"hull"``, one binary per piece and disaggregated
    (convex-hull) variables; ``"bigm"``, one binary per interval of each partitioned dimension
    and big-M rows per piece with M computed from the bounds (the paper's form); ``"auto"``, the
    hull up to `LARGE_HULL_SIZE` dynamics coefficients per grid step and big-M above
    (:meth:`for_model`: the hull's copies make every node's LP grow as pieces x states x variables)."""
    time_limit: float = 60.0
    """Wall-time limit of HiGHS, s."""
    mip_gap: float = 0.01
    """Relative MIP gap at which HiGHS stops."""
    threads: int = 2
    """HiGHS threads."""
    transition_time_limit: float = 20.0
    """Wall-time limit of each p -> q transition MILP, s: a safety net behind `transition_node_limit` (a
    wall-time limit that binds makes the plan depend on the machine's load)."""
    transition_node_limit: int = 20
    """Branch-and-bound nodes of each p -> q transition MILP: the limit that makes plans reproducible (HiGHS
    is deterministic; the paper's pairs stop at their gap within a node, see docs/scheduling.md)."""
    workers: int = 0
    """Processes that solve the p -> q transition MILPs side by side; 0: two (at most the machine's
    cores) for a large model (`LARGE_HULL_SIZE`), else one (starting the processes costs about a
    second, more than a small model's pairs take)."""
    transition_cuts: bool = True
    """Add theta_s >= sum_pq tau_pq z_pqs with tau_pq a lower bound on the p -> q transition time
    (each from a one-slot MILP on the same model): valid, and it tightens the relaxation."""
    refine_transition_ends: bool = False
    """Solve each p -> q transition MILP a second time with the grid step its transition ended
    in cut into parts (at most 8, each at least a control step), so that a transition ending
    between two coarse grid points is not rounded up to the later one (decomposition only; see
    docs/scheduling.md for its measured effect)."""
    inventory_segments: int = 16
    """Segments of the PWL Theta^2 in the inventory cost (only when inventory costs are set)."""
    verbose: bool = False
    """Let HiGHS print its log."""

    def check(self) -> "MILPSettings":
        if self.encoding not in ("auto", "hull", "bigm"):
            raise SolverInputError(f"encoding: expected 'auto', 'hull' or 'bigm', got '{self.encoding}'")
        if not self.time_limit > 0:
            raise SolverInputError(f"time_limit: expected a positive number of seconds, got {self.time_limit}")
        if not self.transition_time_limit > 0:
            raise SolverInputError(f"transition_time_limit: expected a positive number of seconds, got "
                                   f"{self.transition_time_limit}")
        for name in ("threads", "transition_node_limit"):
            if getattr(self, name) < 1:
                raise SolverInputError(f"{name}: expected at least 1, got {getattr(self, name)}")
        if self.workers < 0:
            raise SolverInputError(f"workers: expected 0 (automatic) or more, got {self.workers}")
        if not 0 <= self.mip_gap < 1:
            raise SolverInputError(f"mip_gap: expected a gap in [0, 1), got {self.mip_gap}")
        if self.inventory_segments < 1:
            raise SolverInputError(f"inventory_segments: expected at least 1, got {self.inventory_segments}")
        return self

    def for_model(self, model) -> "MILPSettings":
        """These settings with "auto" encoding and 0 workers decided for `model` (a PWAModel: its pieces, states
        and variables, `LARGE_HULL_SIZE`)."""
        large = hull_size(model) > LARGE_HULL_SIZE
        encoding = ("bigm" if large else "hull") if self.encoding == "auto" else self.encoding
        workers = (min(2, os.cpu_count() or 1) if large else 1) if self.workers == 0 else self.workers
        return self if (encoding, workers) == (self.encoding, self.workers) else dataclasses.replace(
            self, encoding=encoding, workers=workers)


@dataclass(frozen=True)
class SchedulingProblem:
    """The data of the integrated problem (43), checked on construction.

    Cycle time: a number fixes T_c (the paper's MILP); ``None`` leaves it free in
    `cycle_time_bounds`, and the profit per unit time is then maximized exactly by
    Dinkelbach's iterations.
    """

    products: tuple[ProductData, ...]
    """The products (each made in at least one slot)."""
    n_slots: int
    """Number of slots N_s >= number of products."""
    state_names: tuple[str, ...]
    """Names of x's components."""
    input_names: tuple[str, ...]
    """Names of u's components."""
    x_min: np.ndarray
    """State bounds (eq. 24)."""
    x_max: np.ndarray
    u_min: np.ndarray
    """Input bounds (eq. 25)."""
    u_max: np.ndarray
    du_max: np.ndarray
    """Largest input move per control step (eq. 26); scaled by the step length on the grid."""
    quality_margin: np.ndarray
    """x_margin per state: a state within x_ss +- margin meets the product's quality (eqs. 27-29)."""
    grid: TransitionGrid
    """Time grid of the transitions."""
    cycle_time: float | None = None
    """T_c (None: free)."""
    cycle_time_bounds: tuple[float, float] | None = None
    """[T_min, T_max] when the cycle time is free."""
    input_prices: dict[str, InputPrice] = field(default_factory=dict)
    """Cost of each priced input (unpriced inputs cost nothing)."""
    first_product: str | None = None
    """Fix this product in slot 1 (a cyclic schedule has no first slot: this only removes
    rotated copies of every solution)."""
    last_product: str | None = None
    """Fix this product in the last slot (a re-plan ends where the next cycle starts)."""
    soft_demands: bool = False
    """Demands may be missed, each missing unit at the product's shortfall cost (the re-plan that cannot make
    every demand in the time left); False: the demand rows (eqs. 10-11) are hard."""
    production_step: float | None = None
    """Production times Theta_s are whole multiples of this (the control step), so that with
    transitions on the same grid (plant-checked ones are) every slot starts on the control
    grid; None: continuous (sequencing level of the decomposition only)."""
    output_names: tuple[str, ...] = ()
    """Names of the quality outputs y the products' bands may bound."""

    def __post_init__(self):
        self._check()

    def _check(self):
        names = [p.name for p in self.products]
        if not names:
            raise SolverInputError("products: expected at least one product")
        if len(set(names)) != len(names):
            raise SolverInputError(f"products: duplicate names in {names}")
        if self.n_slots < len(names):
            raise SolverInputError(f"slots: {self.n_slots} slots cannot hold {len(names)} products (each is made once "
                                   f"per cycle)")
        if len(names) < 2:
            raise SolverInputError("products: a cyclic schedule needs at least two products")
        nx, nu = len(self.state_names), len(self.input_names)
        for label, value, n in (("x_min", self.x_min, nx), ("x_max", self.x_max, nx), ("u_min", self.u_min, nu),
                                ("u_max", self.u_max, nu), ("du_max", self.du_max, nu),
                                ("quality_margin", self.quality_margin, nx)):
            if np.shape(value) != (n,):
                raise SolverInputError(f"{label}: expected {n} values, got shape {np.shape(value)}")
        if np.any(np.asarray(self.quality_margin) <= 0):
            raise SolverInputError(f"quality_margin: expected positive margins, got {list(self.quality_margin)}")
        for p in self.products:
            self._check_band(p, nx)
        for p in self.products:
            for label in ("production_rate", "demand_rate", "price", "inventory_cost", "shortfall_cost"):
                value = getattr(p, label)
                if not math.isfinite(value) or value < 0:
                    raise SolverInputError(f"products.{p.name}.{label}: expected a number >= 0, got {value}")
            if not p.production_rate > 0:
                raise SolverInputError(f"products.{p.name}.production_rate: expected a number > 0, got "
                                       f"{p.production_rate}")
            for label, value, lo, hi in (("x_ss", p.x_ss, self.x_min, self.x_max),
                                         ("u_ss", p.u_ss, self.u_min, self.u_max)):
                if np.any(value < lo) or np.any(value > hi):
                    raise SolverInputError(f"products.{p.name}.{label}: {list(value)} lies outside the bounds "
                                           f"[{list(lo)}, {list(hi)}]")
        for name, cost in self.input_prices.items():
            if name not in self.input_names:
                raise SolverInputError(f"input_prices.{name}: not an input ({', '.join(self.input_names)})")
            if not math.isfinite(cost.price) or cost.price < 0:
                raise SolverInputError(f"input_prices.{name}.price: expected a number >= 0, got {cost.price}")
        for label in ("first_product", "last_product"):
            value = getattr(self, label)
            if value is not None and value not in names:
                raise SolverInputError(f"{label}: '{value}' is not a product ({', '.join(names)})")
        if self.cycle_time is None:
            if self.cycle_time_bounds is None:
                raise SolverInputError("cycle_time_bounds: needed when the cycle time is free")
            lo, hi = self.cycle_time_bounds
            if not 0 < lo < hi:
                raise SolverInputError(f"cycle_time_bounds: expected 0 < min < max, got {self.cycle_time_bounds}")
        elif not self.cycle_time > 0:
            raise SolverInputError(f"cycle_time: expected a positive time, got {self.cycle_time}")
        if self.production_step is not None and not (math.isfinite(self.production_step) and self.production_step > 0):
            raise SolverInputError(f"production_step: expected a positive time step, got {self.production_step}")

    @property
    def product_names(self) -> list[str]:
        return [p.name for p in self.products]

    def state_margin(self, product: ProductData) -> np.ndarray:
        """The product's half-width per state (inf: free): its band's, else the problem's `quality_margin`."""
        return self.quality_margin if product.band is None else product.band.x_margin

    def output_rows(self, product: ProductData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(H, lo, hi): the product's output band on the model, lo <= H x <= hi (no rows without one)."""
        if product.band is None:
            return np.zeros((0, len(self.state_names))), np.zeros(0), np.zeros(0)
        return product.band.output_rows(product.x_ss)

    def in_model_band(self, product: ProductData, x: np.ndarray, shrink: float = 0.0) -> np.ndarray:
        """Whether model states x (rows, last axis n_x) lie in the product's band, its margins shrunk by the
        fraction `shrink` (the states' margins, and the output rows on the model)."""
        x = np.asarray(x, float)
        inside = np.all(np.abs(x - product.x_ss) <= self.state_margin(product) * (1 - shrink), axis=-1)
        H, lo, hi = self.output_rows(product)
        if len(H):
            y = x @ H.T
            half = 0.5 * (hi - lo) * shrink
            inside &= np.all((y >= lo + half) & (y <= hi - half), axis=-1)
        return inside

    def box_meets_band(self, product: ProductData, L: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Whether the boxes [L_k, U_k] (rows) meet the product's band (states by interval, outputs by the range
        of H x over the box)."""
        margin = self.state_margin(product)
        meets = np.all((U >= product.x_ss - margin) & (L <= product.x_ss + margin), axis=-1)
        H, lo, hi = self.output_rows(product)
        if len(H):
            low, high = row_range(H, L, U)
            meets &= np.all((high >= lo) & (low <= hi), axis=-1)
        return meets

    def _check_band(self, p: ProductData, nx: int) -> None:
        if p.band is None:
            return
        ny = len(self.output_names)
        band = p.band
        for label, value, n in (("x_margin", band.x_margin, nx), ("y_margin", band.y_margin, ny),
                                ("y_target", band.y_target, ny), ("y_at_ss", band.y_at_ss, ny)):
            if np.shape(value) != (n,):
                raise SolverInputError(f"products.{p.name}.band.{label}: expected {n} values, got shape "
                                       f"{np.shape(value)}")
        if np.any(~(band.margin > 0)):
            raise SolverInputError(f"products.{p.name}.band: expected margins > 0, got {band.margin.tolist()}")
        if np.all(np.isinf(band.margin)):
            raise SolverInputError(f"products.{p.name}.band: bounds nothing (every margin infinite)")
        if ny and (band.C is None or np.shape(band.C) != (ny, nx)):
            raise SolverInputError(f"products.{p.name}.band.C: expected the output map's ({ny}, {nx}) rows")

    @property
    def input_price_vector(self) -> np.ndarray:
        """Price of every input (0 where unpriced)."""
        return np.array([self.input_prices[n].price if n in self.input_prices else 0.0 for n in self.input_names])

    @property
    def max_cycle_time(self) -> float:
        return self.cycle_time if self.cycle_time is not None else self.cycle_time_bounds[1]
