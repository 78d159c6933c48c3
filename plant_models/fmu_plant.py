"""`FmuPlant`: any FMI 2.0 or 3.0 FMU, reached through the roles of a plant spec.

Co-Simulation FMUs are stepped with ``doStep``; FMI 2.0 Model-Exchange-only FMUs are
integrated with scipy's ``solve_ivp`` (LSODA) over each communication step.  The instance is
created once; the hot path (set inputs, step, read states) goes through FMPy's loaded
function pointers with preallocated ctypes buffers.  When the FMU has a Model Exchange
interface, a second (ME) instance evaluates the right-hand side f(x, u) at arbitrary points,
which the PWA identification samples; otherwise short responses of a probe instance do.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import FmuError, PlantStepError
from .fmi_instance import STATUS as _STATUS
from .fmi_instance import FmiInstance
from .fmu_archive import acquire_fmu, release_fmu
from .spec import TIME_UNITS, PlantSpec

__all__ = ["FmuPlant", "PlantState", "PlantLink", "LINK_FAILURES"]

_INPUT = "input"


@dataclass
class PlantState:
    """A saved FMU state (``getFMUState``) and the time it belongs to."""

    handle: ctypes.c_void_p
    time: float
    owner: int


#: What a compiled loop stepping a :class:`PlantLink` reports, by code (0: done), to
#: :meth:`FmuPlant.raise_link_failure`.
LINK_FAILURES = {2: "input not finite", 3: "SetReal", 4: "DoStep", 5: "GetReal", 6: "state not finite"}


@dataclass(frozen=True)
class PlantLink:
    """The raw FMI 2.0 Co-Simulation calls of a plant and its buffers, for a compiled loop.

    Addresses (ints) of fmi2SetReal, fmi2DoStep, fmi2GetReal, the component, the value
    references of u and x, and the plant's own buffers of u (the inputs last set) and x (the
    states last read), so that the plant sees what the compiled loop did.  Valid until the plant
    is initialized again or closed.
    """

    set_real: int
    do_step: int
    get_real: int
    component: int
    u_vr: int
    x_vr: int
    u_buffer: int
    x_buffer: int
    time_scale: float
    """FMU time units per hour."""
    u: np.ndarray
    """View of the u buffer."""
    x: np.ndarray
    """View of the x buffer."""

    def pointers(self) -> tuple[int, ...]:
        """The eight addresses, in field order."""
        return (self.set_real, self.do_step, self.get_real, self.component, self.u_vr, self.x_vr, self.u_buffer,
                self.x_buffer)


def _buffer(values) -> ctypes.Array:
    values = list(values)
    return (ctypes.c_double * len(values))(*values)


def _vr_buffer(refs) -> ctypes.Array:
    refs = list(refs)
    return (ctypes.c_uint * len(refs))(*refs)


class FmuPlant:
    """A plant simulated by an FMU, addressed through a :class:`~plant_models.spec.PlantSpec`.

    Parameters
    ----------
    fmu : str or Path
        An FMI 2.0 or 3.0 ``.fmu`` file (FMI 3.0: Co-Simulation).
    spec : PlantSpec
        Maps states, inputs, disturbance inputs, feeds, outputs and parameters to FMU variables.
    x0 : array_like, optional
        Initial state (default: the FMU's start values).
    u0 : array_like, optional
        Initial manipulated inputs (default: the FMU's start values).
    tolerance : float, optional
        Relative tolerance passed at initialization (the project's FMUs use it for
        their internal integrator) and used by the ME integrator.  Default 1e-8.
    start_time : float
        Initial time, in hours (converted to the FMU's time unit).
    instance_name : str
        FMI instance name (appears in log messages).

    Raises
    ------
    FmuError
        If the FMU cannot be opened or a spec variable is missing or has the wrong causality.
    """

    def __init__(
        self,
        fmu: str | Path,
        spec: PlantSpec,
        *,
        x0=None,
        u0=None,
        tolerance: float = 1e-8,
        start_time: float = 0.0,
        instance_name: str = "plant",
    ):
        self.spec = spec
        self.path = Path(fmu)
        self.tolerance = float(tolerance)
        self._scale = TIME_UNITS[spec.time_unit]  # FMU time units per hour: every time here is in hours
        self._opened = acquire_fmu(self.path)
        self._released = False
        self.fmi_version = self._opened.fmi_version
        self._instance: FmiInstance | None = None
        self._evaluator: FmiInstance | None = None
        self._fmu_states: list[PlantState] = []
        try:
            self._variables = {v.name: v for v in self._opened.model_description.modelVariables}
            self._check_roles()
            self._me_index = self._state_indices()
            self.uses_co_simulation = self._opened.has_co_simulation
            self._prepare_buffers()
            self.initialize(x0=x0, u0=u0, start_time=start_time, instance_name=instance_name)
        except BaseException:
            self.close()  # no instance or extraction folder left behind
            raise

    # ------------------------------------------------------------------ set-up

    def _vr(self, name: str) -> int:
        return self._variables[name].valueReference

    def _require(self, name: str, role: str, causalities: tuple[str, ...]) -> None:
        variable = self._variables.get(name)
        where = f"{self.path}: plant spec {self.spec.name}: {role} '{name}'"
        if variable is None:
            raise FmuError(f"{where} is not a variable of the FMU")
        if variable.type not in ("Real", "Float64"):
            raise FmuError(f"{where} has type {variable.type}, expected Real")
        if variable.causality not in causalities:
            raise FmuError(f"{where} has causality '{variable.causality}', expected {' or '.join(causalities)}")

    def _check_roles(self) -> None:
        spec = self.spec
        for s in spec.states:
            self._require(s.name, "state", ("output", "local"))
            if s.start_parameter is not None:
                self._require(s.start_parameter, f"start_parameter of state '{s.name}'", ("parameter",))
        for role, items in (("input", spec.inputs), ("disturbance input", spec.disturbances), ("feed", spec.feeds)):
            for item in items:
                self._require(item.name, role, (_INPUT,))
        for name in spec.output_names:
            self._require(name, "output", ("output", "local"))
        for name in spec.parameters:
            self._require(name, "parameter", ("parameter",))

    def _state_indices(self) -> list[int] | None:
        """Index of each spec state in the ME continuous-state vector (None without ME)."""
        description = self._opened.model_description
        if description.modelExchange is None or self.fmi_version != "2.0":
            return None
        derivatives = [d.variable for d in description.derivatives]
        broken = next((v for v in derivatives if v is None or v.derivative is None), False)
        if broken is not False:
            raise FmuError(f"{self.path}: ModelStructure/Derivatives lists "
                           f"{'an unknown variable' if broken is None else repr(broken.name)}, "
                           "which is not the derivative of a state")
        continuous = [v.derivative.name for v in derivatives]
        missing = [s for s in self.spec.state_names if s not in continuous]
        if missing:
            raise FmuError(
                f"{self.path}: plant spec {self.spec.name}: state '{missing[0]}' is not a continuous state of the FMU "
                f"(continuous states: {', '.join(continuous)})"
            )
        return [continuous.index(s) for s in self.spec.state_names]

    def _prepare_buffers(self) -> None:
        spec = self.spec
        self._x_vr = _vr_buffer(self._vr(n) for n in spec.state_names)
        self._u_vr = _vr_buffer(self._vr(n) for n in spec.input_names)
        self._d_vr = _vr_buffer(self._vr(d.name) for d in spec.disturbances)
        self._y_vr = _vr_buffer(self._vr(n) for n in spec.output_names)
        self._x_buf = _buffer([0.0] * len(spec.states))
        self._u_buf = _buffer([0.0] * len(spec.inputs))
        self._d_buf = _buffer([0.0] * len(spec.disturbances))
        self._y_buf = _buffer([0.0] * len(spec.outputs))
        self._y_view = np.ctypeslib.as_array(self._y_buf) if spec.outputs else np.empty(0)
        self._x_view = np.ctypeslib.as_array(self._x_buf)
        self._u_view = np.ctypeslib.as_array(self._u_buf)
        self._input_names = tuple(spec.input_names)
        self._one_vr = (ctypes.c_uint * 1)()
        self._one_value = (ctypes.c_double * 1)()

    def initialize(self, *, x0=None, u0=None, start_time: float = 0.0, instance_name: str = "plant") -> None:
        """(Re)create the instance and initialize it at `start_time` from `x0`, `u0`."""
        self.close_instances()
        kind = "cs" if self.uses_co_simulation else "me"
        self._instance = FmiInstance(self._opened, kind, instance_name)
        start = self._start_values()
        if x0 is not None:
            x0 = self._vector(x0, len(self.spec.states), "x0")
            start.update(self._state_start(x0))
        if u0 is not None:
            start.update(zip(self.spec.input_names, self._vector(u0, len(self.spec.inputs), "u0")))
        self._instance.setup(self.tolerance, start_time * self._scale, self._by_reference(start))
        if x0 is not None:
            self._check_initialized(self._instance, x0)
        declared = [self._variables[n].start for n in self.spec.input_names]
        self._u_view[:] = [float(start.get(n, 0.0 if d is None else d)) for n,
                           d in zip(self.spec.input_names, declared)]
        self.t = float(start_time)
        self._c = self._instance.c
        self._set_real = self._instance.set_real
        self._get_real = self._instance.get_real
        self._do_step_fn = self._instance.do_step
        if kind == "me":
            self._me_x = np.zeros(len(self._opened.model_description.derivatives))
            self._instance.fmu.getContinuousStates(self._me_x.ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
                                                   self._me_x.size)

    def _state_start(self, x) -> dict[str, float]:
        """Start values that put the states at `x`: each state's start parameter, or the state itself."""
        return {s.start_parameter or s.name: float(value) for s, value in zip(self.spec.states, x)}

    def _check_initialized(self, instance: FmiInstance, x) -> None:
        """Refuse an instance whose states after initialization are not the `x` that was set."""
        read = np.array(instance.get_values(self._x_vr))
        span = np.array([s.max - s.min for s in self.spec.states])
        wrong = np.flatnonzero(~(np.abs(read - x) <= 1e-9 * np.abs(x) + 1e-12 * span))
        if wrong.size:
            i = wrong[0]
            state = self.spec.states[i]
            hint = (f"check that the FMU starts it from parameter '{state.start_parameter}'" if state.start_parameter
                    else "the FMU sets it itself: name the parameter it starts from with start_parameter under "
                         "[[states]] in the plant spec")
            raise FmuError(f"{self.path.name}: state '{state.name}' is {read[i]:.10g} after initialization, "
                           f"{x[i]:.10g} was set; {hint}")

    def _by_reference(self, values: dict[str, float]) -> dict[int, float]:
        return {self._vr(name): value for name, value in values.items()}

    @staticmethod
    def _vector(values, n: int, name: str) -> np.ndarray:
        array = np.asarray(values, dtype=float).reshape(-1)
        if array.size != n:
            raise ValueError(f"{name}: expected {n} value(s), got {array.size}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{name}: values must be finite, got {array.tolist()}")
        return array

    # ------------------------------------------------------------------ stepping

    @property
    def n_states(self) -> int:
        return len(self.spec.states)

    @property
    def n_inputs(self) -> int:
        return len(self.spec.inputs)

    def _fail(self, what: str, status: int) -> None:
        detail = self._instance.last_message() if self._instance else ""
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        function = f"fmi{self.fmi_version[0]}{what}"
        raise PlantStepError(f"{self.path.name}: {function} returned {label} at t = {self.t:g}: "
                             f"{detail or 'no message'}")

    def _write(self, vr: ctypes.Array, buf: ctypes.Array, names, values) -> None:
        n = len(buf)
        values = values.tolist() if type(values) is np.ndarray else [float(v) for v in values]  # one conversion
        if len(values) != n:
            raise PlantStepError(f"{self.path.name}: expected {n} value(s) for {', '.join(names)}, got {len(values)}")
        if not math.isfinite(sum(values)):  # one test for all; the sum of large finite values may overflow
            self._check_finite_inputs(names, values)
        buf[:] = values
        status = self._set_real(self._c, vr, n, buf)
        if status > 1:
            self._fail("SetReal", status)

    def _check_finite_inputs(self, names, values) -> None:
        bad = [i for i in range(len(values)) if not math.isfinite(values[i])]
        if bad:
            raise PlantStepError(f"{self.path.name}: input '{names[bad[0]]}' = {values[bad[0]]} is not finite")

    def set_inputs(self, u) -> None:
        """Set the manipulated inputs u (ordered as the spec's inputs)."""
        self._write(self._u_vr, self._u_buf, self._input_names, u)

    def set_disturbances(self, d) -> None:
        """Set the state-disturbance inputs (ordered as the spec's disturbances).

        A disturbance input adds to its state's derivative: holding it at ``delta / h`` for
        one step of length h moves that state by about ``delta``.
        """
        self._write(self._d_vr, self._d_buf, [d.name for d in self.spec.disturbances], d)

    def set_input(self, name: str, value: float) -> None:
        """Set any input of the FMU by name (a feed condition, for instance)."""
        variable = self._variables.get(name)
        if variable is None or variable.causality != _INPUT:
            inputs = ", ".join(v.name for v in self._variables.values() if v.causality == _INPUT)
            raise FmuError(f"{self.path.name}: '{name}' is not an input of the FMU (inputs: {inputs})")
        self._one_vr[0] = variable.valueReference
        self._write(self._one_vr, self._one_value, [name], [value])

    def tunable_parameters(self) -> list[str]:
        """The FMU's real parameters that may change during a run (variability tunable)."""
        return [v.name for v in self._variables.values()
                if v.causality == "parameter" and v.variability == "tunable" and v.type in ("Real", "Float64")]

    def check_tunable(self, name: str) -> None:
        """Refuse, in one line, a name that is not a tunable parameter of the FMU."""
        variable = self._variables.get(name)
        tunable = self.tunable_parameters()
        if name not in tunable:
            what = ("is not a variable" if variable is None else
                    f"has causality '{variable.causality}' and variability '{variable.variability}'")
            raise FmuError(f"{self.path.name}: parameter '{name}' {what}; only tunable parameters change during a "
                           f"run (tunable: {', '.join(tunable) or 'none'})")

    def set_parameter(self, name: str, value: float) -> None:
        """Change a tunable parameter of the FMU during the run (see :meth:`check_tunable`)."""
        self.check_tunable(name)
        self._one_vr[0] = self._variables[name].valueReference
        self._write(self._one_vr, self._one_value, [name], [value])

    def do_step(self, sample_time: float) -> np.ndarray:
        """Advance the plant by `sample_time` (h) and return the states x(t + h).

        The returned array is a view of an internal buffer, overwritten by the next step:
        copy it to keep it.
        """
        if self._do_step_fn is not None:
            status = self._do_step_fn(self._c, self.t * self._scale, sample_time * self._scale, 1)
            if status > 1:
                self._fail("DoStep", status)
        else:
            self._me_step(sample_time)
        self.t += sample_time
        status = self._get_real(self._c, self._x_vr, len(self._x_buf), self._x_buf)
        if status > 1:
            self._fail("GetReal", status)
        if not math.isfinite(sum(self._x_buf)):  # an FMU can return OK with states that are not numbers
            self._check_finite_states()
        return self._x_view

    def _check_finite_states(self) -> None:
        bad = [(n, v) for n, v in zip(self.spec.state_names, self._x_buf) if not math.isfinite(v)]
        if bad:
            raise PlantStepError(f"{self.path.name}: state {', '.join(n for n, _ in bad)} is not finite "
                                 f"({bad[0][1]}) at t = {self.t:g} although the FMU reported success")

    def link(self) -> PlantLink | None:
        """The plant's raw FMI 2.0 Co-Simulation calls and buffers for a compiled loop (None for Model
        Exchange or FMI 3.0, which step only through :meth:`step`).

        The buffers hold the current states and the inputs last set (or started from).  A loop
        stepping through the link does what :meth:`step` does, in the same order: the
        inputs checked finite and written, fmi2DoStep from `t`, the states read and checked finite;
        it advances :attr:`t` after each step and reports a failure through
        :meth:`raise_link_failure`.
        """
        addresses = self._instance.addresses if self._instance is not None else None
        if addresses is None:
            return None
        self._read_states()
        address = ctypes.addressof
        return PlantLink(*addresses, self._c, address(self._u_vr), address(self._x_vr), address(self._u_buf),
                         address(self._x_buf), float(self._scale), self._u_view, self._x_view)

    def raise_link_failure(self, code: int, status: int, u, sample_time: float) -> None:
        """Raise the error :meth:`step` raises for what a loop stepping the :meth:`link` reported.

        `code` is a key of :data:`LINK_FAILURES`, `status` the FMI status of the failed call, `u`
        the input of the step (refused with code 2), `sample_time` its length, and :attr:`t` its start (the
        states' failures, codes 5 and 6, are reported at t + h, as :meth:`step` reports them).
        """
        what = LINK_FAILURES.get(code)
        if what is None:
            raise ValueError(f"code: expected one of {sorted(LINK_FAILURES)}, got {code}")
        if code >= 5:
            self.t += sample_time
        if code == 2:
            self._check_finite_inputs(self._input_names, [float(v) for v in u])
        elif code == 6:
            self._check_finite_states()
        else:
            self._fail(what, status)
        raise PlantStepError(f"{self.path.name}: {what} at t = {self.t:g}")  # the check above found nothing

    def step(self, u, sample_time: float) -> np.ndarray:
        """Set the inputs `u`, advance by `sample_time` (h), and return x(t + h) (see :meth:`do_step`)."""
        self._write(self._u_vr, self._u_buf, self._input_names, u)
        return self.do_step(sample_time)

    @property
    def x(self) -> np.ndarray:
        """Current states (a copy)."""
        self._read_states()
        return self._x_view.copy()

    def _read_states(self) -> None:
        status = self._get_real(self._c, self._x_vr, len(self._x_buf), self._x_buf)
        if status > 1:
            self._fail("GetReal", status)

    @property
    def u(self) -> np.ndarray:
        """Manipulated inputs last set (a copy)."""
        return self._u_view.copy()

    def limits(self, name: str) -> tuple[float | None, float | None]:
        """The FMU's declared (min, max) of a variable (None where it declares none)."""
        variable = self._variables.get(name)
        if variable is None:
            raise FmuError(f"{self.path.name}: '{name}' is not a variable of the FMU")
        as_float = lambda v: None if v is None else float(v)
        return as_float(variable.min), as_float(variable.max)

    def sha256(self) -> str:
        """SHA-256 of the FMU file (identifies the plant in caches and provenance)."""
        import hashlib

        return hashlib.sha256(self.path.read_bytes()).hexdigest()

    def values(self, names) -> np.ndarray:
        """Current values of FMU variables by name (any causality)."""
        names = list(names)
        unknown = [n for n in names if n not in self._variables]
        if unknown:
            raise FmuError(f"{self.path.name}: '{unknown[0]}' is not a variable of the FMU")
        vr = _vr_buffer(self._vr(n) for n in names)
        out = _buffer([0.0] * len(names))
        status = self._get_real(self._c, vr, len(names), out)
        if status > 1:
            self._fail("GetReal", status)
        return np.array(out[:])

    def outputs(self) -> np.ndarray:
        """The quality outputs y = g(x) the FMU computes now, ordered as the spec's outputs (a buffer the next call
        overwrites: copy it to keep it; empty without outputs)."""
        if not len(self._y_buf):
            return self._y_view
        status = self._get_real(self._c, self._y_vr, len(self._y_buf), self._y_buf)
        if status > 1:
            self._fail("GetReal", status)
        return self._y_view

    def output_values(self, x, u) -> np.ndarray:
        """The outputs g(x) at states `x` (rows), from an instance started there with inputs `u` (the plant's own
        instance untouched).

        Returns
        -------
        ndarray, shape (m, n_y)
        """
        x = np.atleast_2d(np.asarray(x, float))
        u = np.broadcast_to(np.asarray(u, float), (len(x), self.n_inputs))
        out = np.empty((len(x), len(self._y_buf)))
        if self.can_evaluate_derivatives:
            evaluator = self._ensure_evaluator()
            for k in range(len(x)):
                self._me_set_states(evaluator, x[k], u[k])
                out[k] = evaluator.get_values(self._y_vr)
            return out
        if self._evaluator is None:
            self._evaluator = FmiInstance(self._opened, "cs", "probe")
        for k in range(len(x)):
            self._evaluator.reset()
            self._start_at(self._evaluator, x[k], dict(zip(self.spec.input_names, u[k])))
            out[k] = self._evaluator.get_values(self._y_vr)
        return out

    def _me_set_states(self, evaluator: FmiInstance, x, u) -> None:
        n_me = len(self._opened.model_description.derivatives)
        full_x = _buffer([0.0] * n_me)
        evaluator.lib.fmi2GetContinuousStates(evaluator.c, full_x, n_me)
        view = np.ctypeslib.as_array(full_x)
        view[np.array(self._me_index)] = x
        status = max(evaluator.lib.fmi2SetReal(evaluator.c, self._u_vr, len(self._u_vr), _buffer(u)),
                     evaluator.lib.fmi2SetContinuousStates(evaluator.c, full_x, n_me))
        if status > 1:
            raise PlantStepError(f"{self.path.name}: setting x = {list(x)} failed: {evaluator.last_message()}")

    def _me_step(self, h: float) -> None:
        from scipy.integrate import solve_ivp

        fmu = self._instance.fmu
        x = self._me_x
        derivative = np.zeros_like(x)
        x_ptr = x.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        dx_ptr = derivative.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

        def rhs(t, state):
            x[:] = state
            fmu.setTime(t)
            fmu.setContinuousStates(x_ptr, x.size)
            fmu.getDerivatives(dx_ptr, x.size)
            return derivative.copy()

        try:
            solution = solve_ivp(rhs, (self.t * self._scale, (self.t + h) * self._scale), x.copy(), method="LSODA",
                                 rtol=self.tolerance,
                                 atol=self.tolerance * 1e-2)
        except Exception as error:
            raise PlantStepError(f"{self.path.name}: Model Exchange step failed at t = {self.t:g}: "
                                 f"{self._instance.last_message() or error}") from None
        if not solution.success or not np.all(np.isfinite(solution.y[:, -1])):
            raise PlantStepError(f"{self.path.name}: Model Exchange integration failed at t = {self.t:g}: "
                                 f"{solution.message}")
        x[:] = solution.y[:, -1]
        fmu.setTime((self.t + h) * self._scale)
        fmu.setContinuousStates(x_ptr, x.size)
        fmu.completedIntegratorStep()

    # ------------------------------------------------------------------ FMU state

    def get_state(self) -> PlantState:
        """Save the FMU state (``getFMUState``) with the current time."""
        handle = self._instance.get_state()
        state = PlantState(handle=handle, time=self.t, owner=id(self._instance))
        self._fmu_states.append(state)
        return state

    def set_state(self, state: PlantState) -> None:
        """Restore a state saved by :meth:`get_state` or :meth:`deserialize_state`."""
        if state.owner != id(self._instance):
            raise FmuError(f"{self.path.name}: this state belongs to another instance")
        self._instance.set_state(state.handle)
        self.t = state.time
        if not self.uses_co_simulation:
            self._instance.fmu.getContinuousStates(self._me_x.ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
                                                   self._me_x.size)

    def serialize_state(self, state: PlantState) -> bytes:
        """The state as bytes (``serializeFMUState``), time first."""
        data = self._instance.serialize_state(state.handle)
        return np.float64(state.time).tobytes() + data

    def deserialize_state(self, data: bytes) -> PlantState:
        """A state from :meth:`serialize_state` output."""
        time = float(np.frombuffer(data[:8], dtype=np.float64)[0])
        handle = self._instance.deserialize_state(data[8:])
        state = PlantState(handle=handle, time=time, owner=id(self._instance))
        self._fmu_states.append(state)
        return state

    # ------------------------------------------------------------------ right-hand side

    @property
    def can_evaluate_derivatives(self) -> bool:
        """True when the FMU has a Model Exchange interface (f(x, u) at arbitrary points)."""
        return self._me_index is not None

    def derivatives(self, x, u, d=None, *, response_step: float = 1e-5) -> np.ndarray:
        """Evaluate dx/dt = f(x, u, d) through the Model Exchange interface.

        A Co-Simulation-only FMU is probed instead: a second instance is initialized at
        (x, u, d) and stepped by `response_step` and by half of it; the Richardson
        combination 2 D(h/2) - D(h) of the two difference quotients is f to O(h^2).

        Parameters
        ----------
        x : array_like, shape (n_x,) or (m, n_x)
            States, ordered as the spec's states.
        u : array_like, shape (n_u,) or (m, n_u)
            Manipulated inputs.
        d : array_like, optional
            Disturbance inputs (default zero).

        Returns
        -------
        ndarray, shape (n_x,) or (m, n_x)
            The spec states' derivatives.  Feeds are at the spec's nominal values and
            parameters at the spec's values.
        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        u = np.atleast_2d(np.asarray(u, dtype=float))
        single = np.ndim(x) == 2 and x.shape[0] == 1 and u.shape[0] == 1
        if x.shape[1] != self.n_states or u.shape[1] != self.n_inputs or (x.shape[0] != u.shape[0]):
            raise ValueError(f"derivatives: x must be (m, {self.n_states}) and u (m, {self.n_inputs}), "
                             f"got {x.shape} and {u.shape}")
        d = np.zeros((x.shape[0], len(self.spec.disturbances))) if d is None else np.atleast_2d(np.asarray(d, float))
        if not self.can_evaluate_derivatives:
            out = self._response_derivatives(x, u, d, response_step)
            return out[0] if single else out
        out = self._me_derivatives(x, np.hstack([u, d]))
        return out[0] if single else out

    def _me_derivatives(self, x: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """f at every row of x, with the manipulated and disturbance inputs of each row of `inputs`."""
        evaluator = self._ensure_evaluator()
        lib, c = evaluator.lib, evaluator.c
        n_me = len(self._opened.model_description.derivatives)
        full_x, full_dx = _buffer([0.0] * n_me), _buffer([0.0] * n_me)
        lib.fmi2GetContinuousStates(c, full_x, n_me)
        x_view, dx_view = np.ctypeslib.as_array(full_x), np.ctypeslib.as_array(full_dx)
        vr = _vr_buffer(list(self._u_vr) + list(self._d_vr))
        n_in = len(vr)
        in_buf = _buffer([0.0] * n_in)
        in_view = np.ctypeslib.as_array(in_buf)
        index = np.array(self._me_index)
        set_real, set_states, get_derivatives = lib.fmi2SetReal, lib.fmi2SetContinuousStates, lib.fmi2GetDerivatives
        out = np.empty_like(x)
        for k in range(x.shape[0]):
            x_view[index] = x[k]
            in_view[:] = inputs[k]
            status = max(set_real(c, vr, n_in, in_buf), set_states(c, full_x, n_me), get_derivatives(c, full_dx, n_me))
            if status > 1:
                raise PlantStepError(f"{self.path.name}: evaluating f(x, u) at x = {x[k].tolist()}, "
                                     f"u = {inputs[k].tolist()} failed: {evaluator.last_message() or _STATUS[status]}")
            out[k] = dx_view[index] * self._scale  # per hour
        return out

    def _response_derivatives(self, x, u, d, h: float) -> np.ndarray:
        if self._evaluator is None:
            self._evaluator = FmiInstance(self._opened, "cs", "probe")
        probe = self._evaluator
        names = self.spec.input_names + [s.name for s in self.spec.disturbances]
        out = np.empty_like(x)
        for k in range(x.shape[0]):
            inputs = dict(zip(names, np.concatenate([u[k], d[k]])))
            quotients = []
            for step in (h, h / 2):
                probe.reset()
                self._start_at(probe, x[k], inputs)
                probe.call("doStep", 0.0, step * self._scale)
                quotients.append((np.array(probe.get_values(self._x_vr)) - x[k]) / step)
            out[k] = 2 * quotients[1] - quotients[0]
        return out

    def response(self, x, u, steps) -> np.ndarray:
        """The states after each of `steps`, simulated on a fresh instance started at (x, u).

        The instance shares this plant's extracted FMU (no second copy of its library is
        loaded) and leaves this plant's own instance untouched; the initial state is read back
        like every other (see :meth:`initialize`).

        Returns
        -------
        ndarray, shape (len(steps), n_x)
        """
        if not self.uses_co_simulation:
            raise FmuError(f"{self.path.name}: response() steps Co-Simulation instances only")
        x = self._vector(x, self.n_states, "x")
        u = self._vector(u, self.n_inputs, "u")
        instance = FmiInstance(self._opened, "cs", "response")
        try:
            self._start_at(instance, x, dict(zip(self.spec.input_names, u)))
            t, out = 0.0, []
            for step in steps:
                instance.call("doStep", t * self._scale, step * self._scale)
                t += step
                out.append(instance.get_values(self._x_vr))
            return np.array(out)
        finally:
            instance.free()

    def _start_at(self, instance: FmiInstance, x, inputs: dict[str, float]) -> None:
        """Initialize `instance` at time 0 with the states `x` and the `inputs` (by name), and check it took x."""
        start = {**self._start_values(), **self._state_start(x), **inputs}
        instance.setup(self.tolerance, 0.0, self._by_reference(start))
        self._check_initialized(instance, x)

    def _ensure_evaluator(self) -> FmiInstance:
        if self._evaluator is None:
            self._evaluator = FmiInstance(self._opened, "me", "evaluator")
            self._evaluator.setup(self.tolerance, 0.0, self._by_reference(self._start_values()))
        return self._evaluator

    def _start_values(self) -> dict[str, float]:
        """Parameter overrides and nominal feeds of the spec."""
        start = dict(self.spec.parameters)
        start.update({f.name: f.value for f in self.spec.feeds})
        return start

    # ------------------------------------------------------------------ clean-up

    def close_instances(self) -> None:
        for state in self._fmu_states:
            try:
                self._instance.free_state(state.handle)
            except Exception:
                pass  # the instance may already be gone
        self._fmu_states.clear()
        for instance in (self._instance, self._evaluator):
            if instance is not None:
                instance.free()
        self._instance = self._evaluator = None

    def close(self) -> None:
        """Free the FMU instances and delete the extraction folder."""
        self.close_instances()
        if not self._released:
            self._released = True
            release_fmu(self._opened)

    def __enter__(self) -> "FmuPlant":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
