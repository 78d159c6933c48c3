"""Explicit (multiparametric) MPC: FastMPC's QP solved offline, once per PWA piece, for every reference.

For piece i, the condensed QP of :class:`~solvers.mpc.FastMPC` (same weights, horizons, bounds,
soft state bounds, bias estimate) depends on the step's data only through

    theta = (x, u_prev, d_hat, g),    g = K_i x_ref  (K_i = 2 S_i' Qbar, shape (Nc n_u, N n_x)),

because the reference preview x_ref (N rows) enters the QP only in its linear term, as K_i x_ref.
With g as a parameter, one law per piece is **exactly** FastMPC's problem for every reference:
constant or dynamic (a transition's trajectory), any product, any re-plan, any scenario on
the same model.  The cost is Nc n_u parameters instead of n_x for a constant target (SISO at
Nc = 2: the same 2; MIMO: 4 instead of 2, about twice the regions; see docs/mpc.md).

    min_z 1/2 z' P z + (H theta + c)' z   s.t.  A z <= b + F theta,   theta in Theta_i

Theta_i is the piece's cell of the PWA grid for (x, u_prev) (a measured point in piece i lies
there), |d_hat| <= bias_bound x range, and g's interval over references in the state box.
PPOPT solves every piece's mpQP offline (:meth:`ExplicitMPC.prepare`; open-source sub-solvers:
DAQP for QPs, GLPK for LPs) into critical regions {E_r theta <= f_r} with affine laws; laws
are cached on disk keyed by the piece's data and the settings.  Online, the region of theta
is found by :mod:`~solvers.mpc.point_location` (the last region first, then a scan or a
bounding-box tree) and its law gives the move; no law is solved in the loop (counted if one
must be).  A theta in no region (the bias outside its box, say) gets the nearest region's
law clipped to the move and input bounds, flagged in ``ControlInfo.fallback`` and counted.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import SolverFailure, SolverInputError
from .fast import ControlInfo, FastMPC, MPCSettings, Prediction
from . import explicit_step as explicit_step_module
from .info import ExplicitSummary, LoopCounts, OfflineFigures
from .law_claims import LawClaims
from .explicit_step import OUT_INSIDE, OUT_PIECE, OUT_REGION, OUT_VIOLATION, explicit_step, pack
from .point_location import TREE_MIN_REGIONS, RegionTree, bounding_boxes, build_tree, coverage, locate_region
from .qp import next_bias

__all__ = ["ExplicitMPC", "ExplicitLaw", "ExplicitSummary", "LoopCounts", "OfflineFigures", "MpqpSolution", "LawClaims",
           "ALGORITHMS", "MAX_PARAMETERS"]

#: PPOPT's mpQP algorithms by name ("combinatorial" and "graph" call a Gurobi-based check in PPOPT 1.6).
ALGORITHMS = ("geometric", "combinatorial", "graph")
#: Most parameters of one law: PPOPT's geometric mpQP solves the MIMO laws (10 parameters) in about a minute
#: each here; its regions grow exponentially with the parameters, so larger laws are refused before any work.
MAX_PARAMETERS = 10
#: Random points of a law's parameter box that check (and complete) its coverage offline.
COVERAGE_POINTS = 4000
GAP_POINTS_PER_ROUND = 200
#: A law covering less of its box than this is refused (SolverFailure naming the piece).
MIN_COVERAGE = 0.99
_FORMAT = 8  # of the cached law files and of the offline algorithm; part of their key
#: Solves of a law whose PPOPT solution stopped short (its gap filling had to add regions, or its
#: regions miss some of the coverage check's points): PPOPT's geometric algorithm does not stop at
#: the same place every time (docs/mpc.md, "Laws that stop short").
ATTEMPTS = 3
_NO_TREE = tuple(RegionTree.empty().arrays().values())


@dataclass
class MpqpSolution:
    """PPOPT's solution of one piece's mpQP, stacked for point location (what :func:`_solve_mpqp` returns)."""

    E: np.ndarray
    """The regions' inequalities E theta <= f, stacked."""
    f: np.ndarray
    starts: np.ndarray
    """The first row of every region."""
    gains: np.ndarray
    """The scaled moves w's law per region, shape (regions, Nc n_u, n_theta)."""
    offsets: np.ndarray
    """Its offsets, shape (regions, Nc n_u)."""
    tree: RegionTree
    coverage: float
    """Share of the coverage check's random points of the box that lie in a region."""
    seconds: float
    """PPOPT's solve, the gap filling and the tree."""
    added: int
    """Regions the gap filling added to PPOPT's (0: PPOPT's solution was complete)."""

    @property
    def shortfall(self) -> tuple[float, int]:
        """How far the solution stopped short: (the share of the coverage points in no region, the regions
        added); (0, 0) for a complete one."""
        return 1.0 - self.coverage, self.added


@dataclass
class ExplicitLaw:
    """The explicit solution of one piece's mpQP: critical regions, first-move laws, search tree."""

    piece: int
    E: np.ndarray          # stacked region inequalities E theta <= f, shape (rows, n_theta)
    f: np.ndarray          # shape (rows,)
    starts: np.ndarray     # first row of every region
    gains: np.ndarray      # first move's law per region, in input units: (regions, n_u, n_theta)
    offsets: np.ndarray    # (regions, n_u)
    box: np.ndarray        # the parameter box Theta_i, shape (n_theta, 2)
    reference_map: np.ndarray  # K_i: g = K_i x_ref (x_ref flattened over N rows)
    sequences: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))  # w's law per region (predictions)
    sequence_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (regions, Nc n_u), scaled
    tree: RegionTree = field(default_factory=RegionTree.empty)
    offline_time_s: float = 0.0  # PPOPT's solve, the gap filling, the tree's construction
    coverage: float = 1.0  # fraction of random points of the box that lie in a region (checked offline)

    @property
    def n_regions(self) -> int:
        return len(self.starts)

    @property
    def nbytes(self) -> int:
        """Memory of everything the online step reads."""
        arrays = [self.E, self.f, self.starts, self.gains, self.offsets, self.reference_map,
                  *self.tree.arrays().values()]
        return int(sum(a.nbytes for a in arrays))

    def locate(self, theta: np.ndarray, hint: int = -1) -> tuple[int, float]:
        """Region containing theta (or the least violated one) and its largest violation."""
        t = self.tree
        return locate_region(self.E, self.f, self.starts, np.asarray(theta, dtype=float), hint, 1e-7,
                             t.dim, t.split, t.left, t.right, t.first, t.last, t.regions)

    def save(self, path: Path) -> None:
        """Write the law to an ``.npz`` file atomically."""
        path = Path(path)
        arrays = {"piece": np.array(self.piece), "E": self.E, "f": self.f, "starts": self.starts, "gains": self.gains,
                  "offsets": self.offsets, "box": self.box, "reference_map": self.reference_map,
                  "sequences": self.sequences, "sequence_offsets": self.sequence_offsets,
                  "offline_time_s": np.array(self.offline_time_s), "coverage": np.array(self.coverage)}
        arrays.update({f"tree_{k}": v for k, v in self.tree.arrays().items()})
        staging = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(staging, "wb") as handle:
            np.savez(handle, **arrays)
        os.replace(staging, path)

    @classmethod
    def load(cls, path: Path) -> "ExplicitLaw":
        with np.load(path) as data:
            tree = RegionTree(**{k: data[f"tree_{k}"] for k in RegionTree.empty().arrays()})
            return cls(piece=int(data["piece"]), E=data["E"], f=data["f"], starts=data["starts"], gains=data["gains"],
                       offsets=data["offsets"], box=data["box"], reference_map=data["reference_map"], tree=tree,
                       sequences=data["sequences"], sequence_offsets=data["sequence_offsets"],
                       offline_time_s=float(data["offline_time_s"]), coverage=float(data["coverage"]))


class ExplicitMPC:
    """Explicit MPC with the interface of :class:`FastMPC` (``control(x, u_prev, x_ref, u_ref)``) and its moves.

    Call :meth:`prepare` before the loop: it solves (or loads) every piece's law.

    Parameters
    ----------
    model, x_bounds, u_bounds, du_max, settings
        As for :class:`FastMPC` (``mode`` must be ``"local"``).
    algorithm : str
        PPOPT's mpQP algorithm, one of :data:`ALGORITHMS` (default ``"geometric"``).
    tolerance : float
        Largest violation of a region's inequalities still taken as inside.
    bias_bound : float
        Range of the bias parameter d_hat, as a fraction of each state's range (per step).
    tree_min_regions : int
        Laws with at least this many regions get a bounding-box tree (fewer: a scan).
    """

    def __init__(self, model, x_bounds, u_bounds, du_max, settings: MPCSettings | None = None, *,
                 algorithm: str = "geometric", tolerance: float = 1e-7, bias_bound: float = 0.1,
                 tree_min_regions: int = TREE_MIN_REGIONS):
        settings = settings or MPCSettings()
        if settings.mode != "local":
            raise SolverInputError("mode: explicit MPC solves the local-piece problem only ('local')")
        if algorithm not in ALGORITHMS:
            raise SolverInputError(f"algorithm: expected one of {', '.join(ALGORITHMS)}, got {algorithm!r}")
        if not bias_bound > 0:
            raise SolverInputError(f"bias_bound: expected a positive fraction of the state ranges, got {bias_bound}")
        self.fast = FastMPC(model, x_bounds, u_bounds, du_max, settings)
        self.algorithm = algorithm
        self.tolerance = float(tolerance)
        self.bias_bound = bias_bound * self.fast.x_scale
        self.tree_min_regions = int(tree_min_regions)
        self.n_theta = 2 * self.fast.nx + self.fast.nu + self.fast.Nc * self.fast.nu
        if self.n_theta > MAX_PARAMETERS:
            nx, nu, Nc = self.fast.nx, self.fast.nu, self.fast.Nc
            raise SolverInputError(
                f"explicit MPC: a law of {nx} states and {nu} inputs has {self.n_theta} parameters (2 n_x + n_u + "
                f"N_c n_u at control horizon N_c = {Nc}), above the {MAX_PARAMETERS} whose laws PPOPT solves within "
                f"minutes; use the fast controller (--controller fast)"
                + (f", or control_horizon = {max(1, (MAX_PARAMETERS - 2 * nx - nu) // nu)}"
                   if MAX_PARAMETERS - 2 * nx - nu >= nu else ""))
        self.laws: dict[int, ExplicitLaw] = {}
        self.counts = LoopCounts()
        """What the online steps did."""
        """Steps taken, nearest-region fallbacks, and laws that had to be solved inside :meth:`control`."""
        self.offline = OfflineFigures()
        """What :meth:`prepare` did: laws solved and loaded from the cache, PPOPT's time, wall time."""
        self._locates = model.model.partition == "rectangular"  # else the piece is located in Python
        self._out = np.zeros(4)
        self._out[OUT_PIECE] = -1  # no step yet
        self._F = self._I = None
        self._bias_source: np.ndarray | None = None
        self._repack()

    def reset(self) -> None:
        """Forget the bias estimate and the last prediction (the laws are kept)."""
        explicit_step_module.reset(self._F, self._I)
        self._out[OUT_PIECE] = -1  # no step since: no prediction

    @property
    def bias(self) -> np.ndarray:
        """The bias estimate d_hat (as FastMPC's)."""
        return explicit_step_module.bias(self._F, self._I)

    def set_bias(self, value) -> None:
        """Set d_hat from outside (a state estimator's, as :meth:`FastMPC.set_bias`)."""
        explicit_step_module.set_bias(self._F, self._I, value)

    def follow_bias(self, source: np.ndarray | None) -> None:
        """Take d_hat from `source` at every step (as :meth:`FastMPC.follow_bias`)."""
        self._bias_source = source

    def follow_state(self, source: np.ndarray | None) -> None:
        """Nothing: without a compiled plant cycle the loop hands the estimate to :meth:`step` itself."""

    # ------------------------------------------------------------------ offline

    def prepare(self, pieces=None, *, cache_dir: Path | None = None, workers: int = 1) -> dict:
        """Solve or load the law of every piece in `pieces` (default: all) before the loop.

        Parameters
        ----------
        pieces : iterable of int, optional
        cache_dir : Path, optional
            Folder of cached laws (one ``.npz`` per law, keyed by the piece's data and the
            settings); None: no cache.
        workers : int
            Processes solving laws in parallel (one per piece at a time).

        Returns
        -------
        dict
            :attr:`offline` (laws solved and loaded, PPOPT's time, wall time).
        """
        started = time.perf_counter()
        every = range(len(self.fast.model.A)) if pieces is None else pieces
        wanted = [int(p) for p in every if int(p) not in self.laws]
        problems = {p: self.mpqp(p) for p in wanted}  # built once: the cache key and the solve both use it
        files = ({p: Path(cache_dir) / f"explicit_{self.law_key(p, problems[p])}.npz" for p in wanted}
                 if cache_dir else {})
        missing = [piece for piece in wanted if not self._loaded(piece, files.get(piece))]
        with LawClaims(files) as claims:
            mine, theirs = claims.split(missing)  # a law another process is solving is waited for, not solved
            mine = [piece for piece in mine if not self._loaded(piece, files.get(piece))]  # finished meanwhile
            self._store(self._solve_laws([(p, problems[p]) for p in mine], workers), files)
            for piece in theirs:
                claims.wait(piece)
                if not self._loaded(piece, files[piece]):  # the other process did not finish it: solve it here
                    self._store(self._solve_laws([(piece, problems[piece])], 1), files)
        self._repack()
        self._warm_up()
        self.offline.wall_s += time.perf_counter() - started
        return dataclasses.replace(self.offline)

    def _loaded(self, piece: int, path: Path | None) -> bool:
        """Whether the law of `piece` was read from the cache file `path` (into :attr:`laws`)."""
        law = _load_cached(path)
        if law is not None:
            self.laws[piece] = law
            self.offline.loaded += 1
        return law is not None

    def _store(self, laws, files: dict) -> None:
        """Solved `laws` into :attr:`laws`, and each into its cache file (atomically)."""
        for law in laws:
            self.laws[law.piece] = law
            self.offline.solved += 1
            self.offline.solve_s += law.offline_time_s
            if law.piece in files:
                files[law.piece].parent.mkdir(parents=True, exist_ok=True)
                law.save(files[law.piece])

    def _warm_up(self) -> None:
        """One step at a law's centre, then forgotten: numba loads its compiled step (milliseconds) here, not in
        the loop's first step."""
        if not self.laws:
            return
        law = next(iter(self.laws.values()))
        nx, nu = self.fast.nx, self.fast.nu
        centre = law.box[:nx + nu].mean(axis=1)
        counted = dataclasses.replace(self.counts)
        self.control(centre[:nx], centre[nx:], centre[:nx][None, :])
        self.counts = counted  # the warm-up step is not counted
        self.reset()

    def law_key(self, piece: int, problem: dict | None = None) -> str:
        """Digest of everything the law of `piece` depends on (its cache key): the mpQP's arrays themselves
        (`problem`, default :meth:`mpqp`), the algorithm and tolerances, PPOPT's version and the law format."""
        from importlib.metadata import version

        digest = hashlib.sha256()
        for value in (_FORMAT, version("ppopt"), self.algorithm, self.tolerance, self.tree_min_regions):
            digest.update(repr(value).encode())
        for name, array in sorted((problem if problem is not None else self.mpqp(piece)).items()):
            digest.update(name.encode() + np.ascontiguousarray(array, dtype=float).tobytes())
        return digest.hexdigest()[:24]

    def summary(self) -> "ExplicitSummary":
        """Offline and online figures: laws, regions, memory, offline time, fallbacks, laws solved in the loop."""
        regions = [law.n_regions for law in self.laws.values()]
        return ExplicitSummary(laws=len(self.laws), regions_total=int(sum(regions)),
                               regions_max=int(max(regions, default=0)),
                               trees=sum(len(law.tree.dim) > 0 for law in self.laws.values()),
                               coverage_min=float(min((law.coverage for law in self.laws.values()), default=1.0)),
                               memory_bytes=int(sum(law.nbytes for law in self.laws.values())),
                               offline=dataclasses.replace(self.offline),
                               **dataclasses.asdict(self.counts))

    def _solve_laws(self, problems: list[tuple[int, dict]], workers: int):
        """The laws of `problems` (in `workers` processes); a law whose PPOPT solution stopped short (the
        gap filling had to add regions, or the regions miss some of the coverage check's points) is
        solved again, up to `ATTEMPTS` times, and the one with the smallest ``shortfall`` is kept."""
        best: dict[int, tuple] = {}
        pending = list(problems)
        for _ in range(ATTEMPTS):
            for (piece, _problem), result in zip(pending, self._solve_all(pending, workers)):
                if piece not in best or result.shortfall < best[piece].shortfall:
                    best[piece] = result
            pending = [(p, problem) for p, problem in pending if best[p].shortfall > (0.0, 0)]
            if not pending:
                break
        return [self._finish_law(p, problem, best[p]) for p, problem in problems]

    def _solve_all(self, problems: list[tuple[int, dict]], workers: int) -> list[MpqpSolution]:
        arguments = (self.algorithm, self.tree_min_regions, self.tolerance)
        if workers <= 1 or len(problems) <= 1:
            return [_solve_mpqp(p, problem, *arguments) for p, problem in problems]
        from ..parallel import process_pool

        with process_pool(min(workers, len(problems))) as pool:
            futures = [pool.submit(_solve_mpqp, p, problem, *arguments) for p, problem in problems]
            return [future.result() for future in futures]

    def _law_of(self, piece: int, problem: dict) -> ExplicitLaw:
        return self._finish_law(piece, problem, _solve_mpqp(piece, problem, self.algorithm, self.tree_min_regions,
                                                           self.tolerance))

    def _finish_law(self, piece, problem, solution: MpqpSolution) -> ExplicitLaw:
        """The law: the first move in input units (u_0 - u_prev = range * w_0), and w's whole sequence scaled."""
        nu, scale = self.fast.nu, self.fast.u_scale
        return ExplicitLaw(piece=piece, E=solution.E, f=solution.f, starts=solution.starts,
                           gains=solution.gains[:, :nu] * scale[None, :, None],
                           offsets=solution.offsets[:, :nu] * scale,
                           box=problem["box"], reference_map=problem["reference_map"], sequences=solution.gains,
                           sequence_offsets=solution.offsets, tree=solution.tree, offline_time_s=solution.seconds,
                           coverage=solution.coverage)

    def _piece_box(self, piece: int) -> np.ndarray:
        """The (x, u_prev) box of the piece: its grid cell within the state and input bounds, a face on the
        PWA domain's boundary moved out to the bounds (where the piece is located, and extrapolated, outside
        the domain; the paper cases' transition study runs inputs up to the spec's bounds, past the domain).

        A cell that the bounds do not meet keeps its own box.
        """
        grid = self.fast.model.model
        cell, domain = grid.piece_box(piece), grid.bounds
        bounds = np.vstack([self.fast.x_bounds, self.fast.u_bounds])
        low = np.where(cell[:, 0] <= domain[:, 0], bounds[:, 0], np.maximum(cell[:, 0], bounds[:, 0]))
        high = np.where(cell[:, 1] >= domain[:, 1], bounds[:, 1], np.minimum(cell[:, 1], bounds[:, 1]))
        return np.column_stack([low, high]) if np.all(low < high) else cell

    def mpqp(self, piece: int) -> dict:
        """The mpQP of `piece` as arrays (PPOPT's MPQP_Program arguments, the box Theta_i and K_i)."""
        fast = self.fast
        layout, data = fast.layout, fast.piece_qp(piece)
        nx, nu, N, Nc = fast.nx, fast.nu, fast.N, fast.Nc
        n_v, n_moves = 2 * nx + nu, Nc * nu  # v = (x, u_prev, d_hat); g has n_moves entries
        n_theta = n_v + n_moves
        offset = fast.model.C[piece]
        n_move_rows, n_bounded = layout.n_move_rows, len(layout.bounded_rows)
        nz = data.P.shape[0]
        H = np.zeros((nz, n_theta))
        H[:n_moves, :n_v] = data.KF[:, :n_v]  # KF's last columns act on C + d_hat
        H[:n_moves, n_v:] = -np.eye(n_moves)  # - K x_ref = - g
        c = np.zeros(nz)
        c[:n_moves] = data.KF[:, n_v - nx:] @ offset
        c[n_moves:] = fast.settings.slack_penalty
        move_rows = data.G[:n_move_rows]
        upper_rows = data.G[n_move_rows:n_move_rows + n_bounded]
        lower_rows = data.G[n_move_rows + n_bounded:]
        F_bounded = np.hstack([data.F_bounded[:, :n_v], np.zeros((n_bounded, n_moves))])
        free_offset = data.F_bounded[:, n_v - nx:] @ offset
        hold = np.zeros((n_moves, n_theta))  # w_j's input bounds move with u_prev
        hold[:, nx:nx + nu] = np.tile(np.diag(1.0 / fast.u_scale), (Nc, 1))
        w_rows = np.hstack([np.eye(n_moves), np.zeros((n_moves, nx))])
        first = np.hstack([np.eye(nu), np.zeros((nu, nz - nu))])
        slack_rows = np.hstack([np.zeros((nx, n_moves)), np.eye(nx)])
        bounded_first = layout.move_bounded
        move_lower, move_upper = layout.move_row_bounds()
        A = np.vstack([move_rows, -move_rows, upper_rows, -lower_rows, w_rows, -w_rows]
                      + ([first, -first] if bounded_first else []) + [slack_rows, -slack_rows])
        b = np.concatenate([move_upper, -move_lower,
                            layout.x_max - free_offset, -layout.x_min + free_offset,
                            np.tile(fast.u_bounds[:, 1] / fast.u_scale, Nc),
                            -np.tile(fast.u_bounds[:, 0] / fast.u_scale, Nc)]
                           + ([layout.move_step, layout.move_step] if bounded_first else []) + [np.full(nx, 1e6),
                                                                                                np.zeros(nx)])
        F = np.vstack([np.zeros((2 * n_move_rows, n_theta)), -F_bounded, F_bounded, -hold, hold]
                      + ([np.zeros((2 * nu, n_theta))] if bounded_first else []) + [np.zeros((2 * nx, n_theta))])
        A, b, F = _distinct_rows(A, b, F)
        K = data.K
        low, high = np.tile(fast.x_bounds[:, 0], N), np.tile(fast.x_bounds[:, 1], N)
        g_box = np.column_stack([np.minimum(K * low, K * high).sum(axis=1), np.maximum(K * low, K * high).sum(axis=1)])
        box = np.vstack([self._piece_box(piece), np.column_stack([-self.bias_bound, self.bias_bound]), g_box])
        return {"A": A, "b": b, "c": c, "H": H, "Q": np.asarray(data.P), "F": F, "box": box,
                "reference_map": np.ascontiguousarray(K)}

    # ------------------------------------------------------------------ online

    def control(self, x, u_prev, x_ref, u_ref=None) -> tuple[np.ndarray, ControlInfo]:
        """One step: locate the region of theta = (x, u_prev, d_hat, K x_ref) and apply its law.

        Arguments and results as :meth:`FastMPC.control`; ``info.region`` is the critical
        region, ``info.fallback`` ``"nearest region"`` when theta lay in none.  The step is one
        compiled call (:mod:`~solvers.mpc.explicit_step`).
        """
        started = time.perf_counter()
        x = np.asarray(x, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        reference = np.asarray(x_ref, dtype=float)
        if reference.ndim == 1:
            reference = reference[None, :]
        nx, nu = self.fast.nx, self.fast.nu
        if x.shape != (nx,) or u_prev.shape != (nu,) or reference.ndim != 2 or reference.shape[1] != nx \
                or not len(reference):
            raise SolverInputError(f"x, u_prev, x_ref: expected {nx}, {nu} values and rows of {nx}, got shapes "
                                   f"{x.shape}, {u_prev.shape}, {np.shape(x_ref)}")
        piece = -1 if self._locates else self.fast.model.model.locate_point(np.concatenate([x, u_prev]))[0]
        u, out = np.empty(nu), self._out
        if explicit_step(x, u_prev, reference, piece, self._F, self._I, u, out):
            self._law_in_loop(int(out[OUT_PIECE]))
            explicit_step(x, u_prev, reference, piece, self._F, self._I, u, out)
        violation = out[OUT_VIOLATION]
        info = ControlInfo(piece=int(out[OUT_PIECE]), status="solved", solve_time_s=0.0, step_time_s=0.0,
                           region=int(out[OUT_REGION]), outside_domain=out[OUT_INSIDE] == 0.0)
        self.counts.steps += 1
        if violation > self.tolerance:
            info.status = "outside every region"
            info.fallback = "nearest region"
            self.counts.fallbacks += 1
        info.step_time_s = info.solve_time_s = time.perf_counter() - started
        return u, info

    @property
    def horizon(self) -> int:
        """The prediction horizon N (steps)."""
        return self.fast.N

    def pending_bias(self, x) -> np.ndarray:
        """The d_hat the next step will use when it measures `x` (as :meth:`FastMPC.pending_bias`)."""
        if self._bias_source is not None:
            return self._bias_source.copy()
        return next_bias(x, self.prediction(), self.bias, self.fast.settings.bias_gain)

    def prediction(self) -> Prediction | None:
        """The states and inputs the last step's region predicts over the horizon (None before a step).

        The region's law gives the whole sequence w(theta) of the QP (not only the first move), and
        the prediction is FastMPC's F v + S w on the piece (:meth:`FastMPC.predict`).  After a
        nearest-region fallback it is that region's sequence, not clipped.
        """
        piece, region = int(self._out[OUT_PIECE]), int(self._out[OUT_REGION])
        if piece < 0 or piece not in self.laws:
            return None
        law, fast, theta = self.laws[piece], self.fast, explicit_step_module.theta(self._F, self._I)
        w = law.sequences[region] @ theta + law.sequence_offsets[region]
        n_v = 2 * fast.nx + fast.nu
        v = theta[:n_v].copy()
        v[fast.nx + fast.nu:] += fast.model.C[piece]  # theta holds d_hat, v holds C_i + d_hat
        return fast.predict(piece, v, w)

    def step(self, x, u_prev, x_ref, u_ref=None) -> tuple[np.ndarray, ControlInfo]:
        """The loop's call, as :meth:`FastMPC.step` (here the same as :meth:`control`: new arrays each step)."""
        if self._bias_source is not None:
            self.set_bias(self._bias_source)
        return self.control(x, u_prev, x_ref, u_ref)

    def link(self, plant, sample_time: float) -> None:
        """None: the explicit law has no compiled plant cycle (the loop calls :meth:`step`, then the plant)."""
        return None

    def _law_in_loop(self, piece: int) -> None:
        """A law :meth:`prepare` did not provide, solved now (an error the summary counts)."""
        self.counts.law_solves_in_loop += 1
        self.laws[piece] = self._law_of(piece, self.mpqp(piece))
        self._repack()

    def _repack(self) -> None:
        """The laws in the compiled step's arrays, the state (bias estimate, last prediction) kept."""
        self._F, self._I = pack(self, (self._F, self._I) if self._F is not None else None)


def _active_sets(solved) -> list[tuple]:
    """Active sets to build a point's critical region from: the QP solver's, then its strongly active part.

    At a point where a constraint is active with a zero multiplier (weakly active: primal
    degenerate), the solver's set gives an empty region; without the weak ones it is the
    region's (measured on MIMO at N = 20: 30 of 40 such points).
    """
    if solved is None:
        return []
    active = tuple(int(i) for i in solved.active_set)
    dual = np.asarray(solved.dual, dtype=float).ravel()
    strong = tuple(i for i in active if i < len(dual) and abs(dual[i]) > 1e-9)
    return [active] + ([strong] if strong != active else [])


def _distinct_rows(A: np.ndarray, b: np.ndarray, F: np.ndarray, tolerance: float = 1e-6):
    """The constraints A z <= b + F theta without rows that repeat an earlier one to `tolerance` (relative).

    At long horizons on a fast piece the state bounds at steps 7, 11, ..., 19 are nearly the same
    affine function of (z, theta) (A_i^k vanishes): PPOPT then meets primal degenerate active
    sets whose critical regions come out empty (MIMO, N = 16-20: 2.2 % of the box in no region;
    with repeats to 1e-7 dropped 0.2 %, to 1e-6 none).  The moves stay FastMPC's to 1e-6 of the
    input range (tested).
    """
    rows = np.hstack([A, -F, b[:, None]])
    unit = rows / np.maximum(np.linalg.norm(rows, axis=1, keepdims=True), 1e-300)
    kept: list[int] = []
    for i in range(len(rows)):
        if all(np.max(np.abs(unit[i] - unit[j])) > tolerance for j in kept):
            kept.append(i)
    return A[kept], b[kept], F[kept]


def _load_cached(path: Path | None) -> ExplicitLaw | None:
    """The law in `path`, or None when there is none or it cannot be read (it is then solved again)."""
    if path is None or not path.is_file():
        return None
    try:
        return ExplicitLaw.load(path)
    except (OSError, ValueError, KeyError, EOFError):
        return None


def _solve_mpqp(piece: int, problem: dict, algorithm: str, tree_min_regions: int, tolerance: float):
    """PPOPT's solution of one piece's mpQP, stacked for point location (runs in a worker process too).

    Returns
    -------
    MpqpSolution
    """
    from ppopt.mp_solvers.solve_mpqp import mpqp_algorithm, solve_mpqp
    from ppopt.mpqp_program import MPQP_Program
    from ppopt.solver import Solver

    began = time.perf_counter()
    box = problem["box"]
    n_theta = len(box)
    A_t = np.vstack([np.eye(n_theta), -np.eye(n_theta)])
    b_t = np.concatenate([box[:, 1], -box[:, 0]])
    hint = "; a shorter control horizon (or horizon) gives a smaller mpQP"
    try:
        program = MPQP_Program(problem["A"], problem["b"][:, None], problem["c"][:, None], problem["H"], problem["Q"],
                               A_t, b_t[:, None], problem["F"], solver=Solver({"qp": "daqp", "lp": "glpk"}))
    except (np.linalg.LinAlgError, ValueError, ArithmeticError) as error:
        raise SolverFailure(f"explicit MPC: PPOPT could not set up the mpQP of piece {piece} "
                            f"({type(error).__name__}: {error}){hint}", status="mpqp failed") from error
    failure = None
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # PPOPT prints its progress
            found = list(solve_mpqp(program, getattr(mpqp_algorithm, algorithm)).critical_regions)
    except (np.linalg.LinAlgError, ValueError, ArithmeticError) as error:  # e.g. a singular KKT system mid-way
        found, failure = [], f" (PPOPT's {algorithm} algorithm stopped: {type(error).__name__}: {error})"
    regions = _fill_gaps(program, found, box, tolerance, np.random.default_rng([piece, 0]))
    if not regions:
        raise SolverFailure(f"explicit MPC: no critical region for piece {piece}{failure or ''}{hint}", status="empty")
    E, f, starts = _stack(regions)
    covered = coverage(E, f, starts, _sample(box, COVERAGE_POINTS, np.random.default_rng([piece, 1])), tolerance)
    if covered < MIN_COVERAGE:
        raise SolverFailure(f"explicit MPC: the regions of piece {piece} cover {covered:.1%} of its parameter box "
                            f"(at least {MIN_COVERAGE:.0%} expected){failure or ''}{hint}", status="incomplete")
    n_w = problem["reference_map"].shape[0]  # K_i: (Nc n_u, N n_x); z = [w, slacks]
    gains, offsets = np.array([r.A[:n_w] for r in regions]), np.array([np.asarray(r.b).ravel()[:n_w] for r in regions])
    tree = RegionTree.empty()
    if len(regions) >= tree_min_regions:
        tree = build_tree(bounding_boxes(E, f, starts, box, pad=tolerance), box)
    return MpqpSolution(E=E, f=f, starts=starts, gains=gains, offsets=offsets, tree=tree, coverage=covered,
                        seconds=time.perf_counter() - began, added=len(regions) - len(found))


def _stack(regions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The regions' inequalities stacked (E, f) and each region's first row."""
    E = np.ascontiguousarray(np.vstack([r.E for r in regions]))
    f = np.concatenate([np.asarray(r.f).ravel() for r in regions])
    starts = np.concatenate([[0], np.cumsum([r.E.shape[0] for r in regions])[:-1]]).astype(np.intp)
    return E, f, starts


def _sample(box: np.ndarray, count: int, rng) -> np.ndarray:
    return box[:, 0] + rng.random((count, len(box))) * (box[:, 1] - box[:, 0])


def _fill_gaps(program, regions: list, box: np.ndarray, tolerance: float, rng, rounds: int = 12) -> list:
    """PPOPT's regions completed where random points of the box lie in none.

    PPOPT's geometric algorithm can stop short (measured: a SISO law at N = 4 covered 76 % of
    its box; a MIMO law at N = 16 had one region, or PPOPT stopped on a singular KKT system).
    Every QP of the box is feasible (soft state bounds), so a point in no region is a gap: the
    QP is solved there, and the critical region of its active set (generically unique at a
    random point) is added.  Rounds go on while they add regions (from none at all if PPOPT
    stopped).
    """
    from ppopt.utils.mpqp_utils import gen_cr_from_active_set

    known = {tuple(int(i) for i in r.active_set) for r in regions}
    for _ in range(rounds):
        E, f, starts = _stack(regions) if regions else (np.zeros((0, len(box))), np.zeros(0), np.zeros(0, np.intp))
        points = _sample(box, COVERAGE_POINTS, rng)
        gaps = [p for p in points if not regions or locate_region(E, f, starts, p, -1, tolerance,
                                                                  *_NO_TREE)[1] > tolerance]
        added = 0
        for point in gaps[:GAP_POINTS_PER_ROUND]:
            solved = program.solve_theta(point[:, None])
            for active in _active_sets(solved):
                if active in known:
                    continue
                known.add(active)
                try:
                    region = gen_cr_from_active_set(program, list(active), check_full_dim=True)
                except (np.linalg.LinAlgError, ValueError):
                    region = None
                if region is not None:
                    regions.append(region)
                    added += 1
                    break
        if not added:
            break
    return regions
