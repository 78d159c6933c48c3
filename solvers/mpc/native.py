"""The compiled FastMPC step: load and call ``cpp/fast_step.cpp``.

The C++ step does in one call what :meth:`FastMPC.control` does on the ``"piqp"`` backend
(bias update, piece location, QP vectors, the screened QP, the full QP when needed, the clipped
input), with the QPs on DAQP's C solver (dual active set, warm-started) or PIQP's C++ solver
(``MPCSettings.qp_solver``), so that the time of a step is the solver's plus about a microsecond;
:class:`LinkedCycle` also steps an FMU in the same call.  It is the extension module
``solvers.mpc._fastmpc``, built when the package is installed (CMakeLists.txt, with PIQP's
headers and DAQP's C sources of the pinned piqp and daqp versions: ``cpp/fetch_sources.py``);
nothing is built or downloaded at run time.
"""

from __future__ import annotations

import ctypes
import functools
import importlib

import numpy as np

from ..errors import SolverFailure, SolverInputError
from .info import (INFO_FALLBACK, INFO_FIELDS, INFO_FULL_QP, INFO_ITERATIONS, INFO_OUTSIDE, INFO_PIECE,
                   INFO_QP_FALLBACKS, INFO_SLACK, INFO_SOLVE_TIME, INFO_SOLVER, INFO_STATUS, INFO_STEP_TIME, QP_SOLVERS,
                   ControlInfo)

__all__ = ["NativeBuildError", "NativeStep", "StepInfo", "LinkedCycle", "load"]

#: DAQP's exit flags (its constants.h) by value.
DAQP_EXIT_FLAGS = {5: "feasible", 4: "optimal (inexact)", 3: "constrained point", 2: "soft optimal", 1: "optimal",
                   -1: "infeasible", -2: "cycling", -3: "unbounded", -4: "iteration limit", -5: "nonconvex",
                   -6: "overdetermined initial active set", -7: "time limit", -8: "unsupported"}
MODULE = "solvers.mpc._fastmpc"
_library = None


class NativeBuildError(SolverInputError):
    """The compiled step is not there (the package was installed without it); the message says what to do."""


def load():
    """(the extension module, the same library through ctypes for the set-up calls), loaded once.

    Raises
    ------
    NativeBuildError
        When the package was installed without its compiled step.
    """
    global _library
    if _library is None:
        try:
            module = importlib.import_module(MODULE)
        except ImportError as error:
            raise NativeBuildError(f"native FastMPC: the compiled step {MODULE} is not installed ({error}); reinstall "
                                   "the package (pip install .) where cmake, a C++ compiler and Eigen 3 are, or use "
                                   "backend='piqp' ([control] backend in a scenario)") from None
        lib = ctypes.CDLL(module.__file__)
        p, i = ctypes.c_void_p, ctypes.c_int
        lib.fastmpc_create.restype = p
        lib.fastmpc_create.argtypes = [p] * 7
        lib.fastmpc_set_slack_penalty.argtypes = [p, ctypes.c_double]
        lib.fastmpc_set_locator.argtypes = [p, i] + [p] * 6
        lib.fastmpc_set_piece.argtypes = [p, i, i] + [p] * 10
        lib.fastmpc_set_outputs.argtypes = [p, p, p]
        lib.fastmpc_reset.argtypes = [p]
        lib.fastmpc_bias.argtypes = [p, p]
        lib.fastmpc_set_bias.argtypes = [p, p]
        lib.fastmpc_follow_bias.argtypes = [p, p]
        lib.fastmpc_follow_state.argtypes = [p, p]
        lib.fastmpc_last_plan.argtypes = [p, p, p]
        lib.fastmpc_destroy.argtypes = [p]
        lib.fastmpc_link_plant.argtypes = [p, p, ctypes.c_double, ctypes.c_double]
        lib.fastmpc_plant_status.argtypes = [p]
        if lib.fastmpc_info_size() != len(INFO_FIELDS):
            raise SolverFailure("native FastMPC: the library's info layout differs from native.py", "mismatch")
        _library = module, lib
    return _library


def _pointer(array: np.ndarray) -> int:
    return array.ctypes.data


class StepInfo:
    """What the compiled step's last call did, read from its info buffer (the next call overwrites it).

    It has the attributes of :class:`~solvers.mpc.fast.ControlInfo` (``step_time_s`` is the
    compiled step's own time); :meth:`snapshot` copies them into a ControlInfo.
    """

    __slots__ = ("_values", "inside")

    def __init__(self, values: np.ndarray):
        self._values = values
        self.inside = True  # set by the caller that located the piece itself

    values = property(lambda self: self._values, doc="The info vector itself (fields `INFO_FIELDS`).")

    piece = property(lambda self: int(self._values[INFO_PIECE]), doc="PWA piece of the measured (x, u_prev).")
    solve_time_s = property(lambda self: float(self._values[INFO_SOLVE_TIME]), doc="The QP solvers' own time.")
    iterations = property(lambda self: int(self._values[INFO_ITERATIONS]), doc="Solver iterations.")
    slack = property(lambda self: float(self._values[INFO_SLACK]), doc="Largest scaled state-bound violation accepted.")
    outside_domain = property(lambda self: self._values[INFO_OUTSIDE] == 1 or not self.inside,
                              doc="Outside the PWA domain.")
    fallback = property(lambda self: "previous input" if self._values[INFO_FALLBACK] else None,
                        doc="The law used instead.")
    full_qp = property(lambda self: self._values[INFO_FULL_QP] == 1, doc="The QP with the state bounds was solved.")
    step_time_s = property(lambda self: float(self._values[INFO_STEP_TIME]), doc="The compiled step's own time.")
    qp_fallbacks = property(lambda self: int(self._values[INFO_QP_FALLBACKS]), doc="QPs DAQP failed and PIQP solved.")
    region = None

    @property
    def status(self) -> str:
        """ "solved", or the last solver's name and status word."""
        values = self._values
        if not values[INFO_FALLBACK]:
            return "solved"
        if values[INFO_SOLVER] == 1:
            return f"daqp: {DAQP_EXIT_FLAGS.get(int(values[INFO_STATUS]), int(values[INFO_STATUS]))}"
        import piqp

        return str(piqp.Status(int(values[INFO_STATUS])))

    def snapshot(self):
        """A :class:`~solvers.mpc.fast.ControlInfo` with these values."""
        (piece, _, solve_time, iterations, slack, outside, fallback, full_qp, _, _, step_time, _,
         qp_fallbacks) = self._values.tolist()
        return ControlInfo(piece=int(piece), status=self.status if fallback else "solved", solve_time_s=solve_time,
                           step_time_s=step_time, fallback="previous input" if fallback else None,
                           outside_domain=outside == 1 or not self.inside, slack=slack, iterations=int(iterations),
                           full_qp=full_qp == 1, qp_fallbacks=int(qp_fallbacks))


class NativeStep:
    """One compiled controller: the C++ twin of a local-mode :class:`FastMPC`.

    Parameters
    ----------
    mpc : FastMPC
        The controller whose settings, bounds and condensed pieces it uses.
    """

    def __init__(self, mpc):
        module, self._lib = load()
        lib = self._lib
        self._mpc = mpc
        n_pieces = len(mpc.model.A)
        layout = mpc.layout
        sizes = np.array([mpc.nx, mpc.nu, mpc.N, mpc.Nc, layout.n_move_rows, len(layout.x_min), n_pieces,
                          int(mpc.settings.screen_state_bounds), QP_SOLVERS.index(mpc.settings.qp_solver),
                          int(mpc.settings.daqp_max_iter)],
                         dtype=np.intc)
        reals = np.array([mpc.settings.tolerance, mpc.settings.bias_gain, layout.x_scale_max,
                          mpc.settings.daqp_tolerance])
        arrays = [np.ascontiguousarray(a, dtype=a.dtype) for a in  # alive (and contiguous) while C copies them
                  (sizes, reals, mpc.u_bounds[:, 0], mpc.u_bounds[:, 1], mpc.du_max, layout.x_min, layout.x_max)]
        self._handle = lib.fastmpc_create(*(_pointer(a) for a in arrays))
        lib.fastmpc_set_slack_penalty(self._handle, float(mpc.settings.slack_penalty))
        self.locates = mpc.model.model.partition == "rectangular"
        if self.locates:
            self._set_locator(mpc.model.model)
        self._u = np.zeros(mpc.nu)
        self._bias_in = np.zeros(mpc.nx)
        self._info = np.zeros(len(INFO_FIELDS))
        lib.fastmpc_set_outputs(self._handle, _pointer(self._u), _pointer(self._info))
        self._step = functools.partial(module.step, self._handle)
        self.cycle = functools.partial(module.cycle, self._handle)
        """cycle(x_ref, t) -> code: one step of the linked plant (see :meth:`link`, :class:`LinkedCycle`)."""
        self.u = self._u
        """The output buffer of the input (overwritten by every step)."""
        self.attached = None
        """The LinkedCycle whose plant the compiled step steps now (see :meth:`link`)."""
        self._ready: set[int] = set()
        self.info = StepInfo(self._info)
        n_v = 2 * mpc.nx + mpc.nu
        self._plan_vw = np.zeros(n_v + mpc.Nc * mpc.nu)  # [v, w] in one buffer: FastMPC.predict takes it whole
        self._plan_v, self._plan_w = self._plan_vw[:n_v], self._plan_vw[n_v:]
        self._plan_pointers = (_pointer(self._plan_v), _pointer(self._plan_w))
        self._last_plan = lib.fastmpc_last_plan

    def _set_locator(self, grid) -> None:
        tables = grid.locate_tables  # (inner breakpoints, input index, stride) per partitioned dimension
        dims = np.array([d for _, d, _ in tables], dtype=np.intc)
        strides = np.array([s for _, _, s in tables], dtype=np.intc)
        counts = np.array([len(inner) for inner, _, _ in tables], dtype=np.intc)
        inner = np.concatenate([np.asarray(b, float) for b, _, _ in tables] + [np.zeros(1)])
        lo, hi = np.ascontiguousarray(grid.bounds[:, 0]), np.ascontiguousarray(grid.bounds[:, 1])
        self._lib.fastmpc_set_locator(self._handle, len(dims),
                                      *(_pointer(a) for a in (dims, strides, counts, inner, lo, hi)))

    def add_piece(self, piece: int) -> None:
        """Hand the condensed matrices of `piece` over (PIQP's solvers are set up there)."""
        mpc = self._mpc
        data = mpc.piece_qp(piece)
        n_w = mpc.Nc * mpc.nu
        G_relaxed = data.G_relaxed if data.G_relaxed is not None else np.zeros((0, n_w))
        AB = mpc.AB[piece]
        C = mpc.model.C[piece]
        arrays = [np.ascontiguousarray(a, dtype=float) for a in
                  (data.KF, data.K, data.F_bounded, data.S_bounded, data.P, data.G, data.P_relaxed, G_relaxed, AB, C)]
        code = self._lib.fastmpc_set_piece(self._handle, piece, int(mpc.settings.max_iter),
                                           *(_pointer(a) for a in arrays))
        if code != 0:
            raise SolverInputError(f"piece: expected an index below {len(mpc.model.A)}, got {piece}")
        self._ready.add(piece)

    def control(self, x, u_prev, reference, u_ref=None) -> tuple[np.ndarray, StepInfo]:
        """u and the info of one step (both buffers the next step overwrites); `u_ref` is not used.

        `x`, `u_prev` and `reference` as :meth:`FastMPC.control` takes them (float64 arrays of
        the right shapes go straight to the compiled code; anything else is converted first, or
        refused with a SolverInputError naming it).  `reference` is one row of n_x values
        (constant) or rows for steps 1..N (fewer are padded with the last, more are cut).
        """
        if self.locates:
            try:
                if self._step(x, u_prev, reference, -1) == 0:
                    return self._u, self.info
            except (TypeError, ValueError):
                pass
        return self._control_checked(*self._mpc.native_arguments(x, u_prev, reference))

    def _control_checked(self, x, u_prev, reference):
        """The step on checked arrays: the piece located here where the compiled code cannot, handed over when
        missing."""
        piece = -1
        self.info.inside = True
        if not self.locates:
            piece, self.info.inside = self._mpc.model.model.locate_point(np.concatenate([x, u_prev]))
        while self._step(x, u_prev, reference, piece):
            self.add_piece(int(self._info[INFO_PIECE]))
        return self._u, self.info

    def link(self, plant, sample_time: float) -> LinkedCycle:
        """A :class:`LinkedCycle` stepping `plant` (an FmuPlant with a link) by `sample_time` (h) under this
        controller."""
        link = plant.link()
        if link is None or not self.locates:
            raise SolverInputError("link: the compiled cycle needs an FMI 2.0 Co-Simulation plant and a rectangular "
                                   "grid")
        if (link.u.size, link.x.size) != (self._mpc.nu, self._mpc.nx):
            raise SolverInputError(f"link: the plant has {link.u.size} input(s) and {link.x.size} state(s), the "
                                   f"controller {self._mpc.nu} and {self._mpc.nx}")
        cycle = LinkedCycle(self, plant, link, float(sample_time))
        self.attach(cycle)
        return cycle

    def attach(self, cycle: LinkedCycle) -> None:
        """Make `cycle`'s plant the one the compiled step steps (one at a time per controller)."""
        link = cycle.link
        self._lib.fastmpc_link_plant(self._handle, (ctypes.c_void_p * 8)(*link.pointers()), link.time_scale,
                                     cycle.sample_time)
        self.attached = cycle

    def complete_cycle(self, code: int, reference, plant, sample_time: float) -> None:
        """Finish a cycle that returned `code`: hand missing pieces over and cycle again, or raise the plant's error."""
        while code == 1:
            self.add_piece(int(self._info[INFO_PIECE]))
            code = self.cycle(reference, plant.t)
        if code:
            plant.raise_link_failure(code, self._lib.fastmpc_plant_status(self._handle), self._u, sample_time)

    def reset(self) -> None:
        """Forget the bias estimate, the last prediction and DAQP's workspaces (set up again when next used)."""
        self._lib.fastmpc_reset(self._handle)

    def bias(self) -> np.ndarray:
        """The current bias estimate d_hat."""
        out = np.zeros(self._mpc.nx)
        self._lib.fastmpc_bias(self._handle, _pointer(out))
        return out

    def set_bias(self, value: np.ndarray) -> None:
        """Set d_hat from outside (a state estimator's; with ``bias_gain`` 0 it is kept until set again)."""
        self._bias_in[:] = value
        self._lib.fastmpc_set_bias(self._handle, _pointer(self._bias_in))

    def follow_bias(self, source: np.ndarray | None) -> None:
        """Read d_hat from `source` (a float64 buffer of n_x values its owner keeps alive and up to date) at the start
        of every step; None: stop."""
        self._bias_source = source  # kept alive while C++ reads it
        self._lib.fastmpc_follow_bias(self._handle, None if source is None else _pointer(source))

    def follow_state(self, source: np.ndarray | None) -> None:
        """A plant cycle controls from `source` (n_x float64 values its owner keeps alive and up to date: a state
        estimate) instead of the plant's state; None: from the plant's state."""
        self._state_source = source
        self._lib.fastmpc_follow_state(self._handle, None if source is None else _pointer(source))

    def last_plan(self) -> tuple[int, np.ndarray, np.ndarray]:
        """(piece, v, w) of the last step: v = [x, u_prev, C + d_hat], w the QP's solution (0 after a fallback);
        piece -1 before the first step.  v and w are buffers the next call overwrites."""
        piece = self._last_plan(self._handle, *self._plan_pointers)
        return piece, self._plan_v, self._plan_w

    def last_plan_stacked(self) -> tuple[int, np.ndarray]:
        """(piece, [v, w]) of the last step, as :meth:`last_plan` (one buffer the next call overwrites)."""
        return self._last_plan(self._handle, *self._plan_pointers), self._plan_vw

    def __del__(self):
        handle, self._handle = getattr(self, "_handle", None), None
        if handle:
            self._lib.fastmpc_destroy(handle)


class LinkedCycle:
    """One sample step of an FMU plant under a compiled controller, in one compiled call.

    Calling it with the reference does what ``u, info = controller.step(x, plant.u, x_ref)``
    then ``plant.step(u, sample_time)`` do, the plant's checks included, without Python in between: the
    control step on the plant's states and last input, that input checked and written, fmi2DoStep,
    the states read and checked.  A failure raises the plant's own error.  :attr:`x`, :attr:`u`
    and :attr:`info` are the buffers the next call overwrites.  A controller steps one plant at
    a time: a cycle whose controller was linked to another plant since attaches its own again.
    """

    __slots__ = ("_native", "_plant", "link", "sample_time", "_cycle", "x", "u", "info")

    def __init__(self, native: NativeStep, plant, link, sample_time: float):
        self._native, self._plant, self._cycle = native, plant, native.cycle
        self.link, self.sample_time = link, sample_time
        """The plant's :class:`~plant_models.fmu_plant.PlantLink`, and the sample step in hours."""
        self.x = link.x
        """The plant's states after the last step (its own buffer)."""
        self.u = native.u
        """The input applied over the last step."""
        self.info = native.info
        """What the last control step did (a StepInfo)."""

    def __call__(self, reference) -> None:
        plant, native = self._plant, self._native
        if native.attached is not self:
            native.attach(self)
        code = self._cycle(reference, plant.t)
        if code:
            native.complete_cycle(code, reference, plant, self.sample_time)
        plant.t += self.sample_time
