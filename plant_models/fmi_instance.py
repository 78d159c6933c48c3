"""One FMU instance behind a version-neutral interface (FMI 2.0 CS/ME, FMI 3.0 CS).

`FmuPlant` talks to an instance through these methods only; the hot path uses the raw
function pointers FMPy has loaded (`set_real`, `get_real`, `do_step`), all with the FMI 2.0
calling pattern ``f(instance, value_references, n, values)``.
"""

from __future__ import annotations

import ctypes
from collections import deque

from .errors import FmuError, PlantStepError
from .fmu_archive import OpenedFmu

__all__ = ["FmiInstance", "STATUS"]

STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]


def _lean(function, *argtypes):
    """The C function `function` (loaded by FMPy) through a prototype that keeps the GIL and takes its
    pointers as ``void *``: FMPy's prototypes convert every argument to a typed pointer and
    release the GIL on each call, which cost a third of a microsecond per call on the hot path."""
    return ctypes.PYFUNCTYPE(ctypes.c_int, *argtypes)(ctypes.cast(function, ctypes.c_void_p).value)


def _status_name(status: int) -> str:
    return STATUS[status] if 0 <= status < len(STATUS) else str(status)


class FmiInstance:
    """An instantiated FMU (``kind`` ``"cs"`` or ``"me"``) that records its last log messages."""

    def __init__(self, opened: OpenedFmu, kind: str, name: str):
        self.version = opened.fmi_version
        self.path = opened.path
        self.kind = kind
        self.messages: deque[str] = deque(maxlen=8)
        description = opened.model_description
        interface = description.coSimulation if kind == "cs" else description.modelExchange
        if self.version == "3.0" and kind != "cs":
            raise FmuError(f"{opened.path}: FMI 3.0 Model Exchange is not supported (use its Co-Simulation interface)")
        arguments = dict(guid=description.guid, unzipDirectory=str(opened.unzipdir),
                         modelIdentifier=interface.modelIdentifier, instanceName=name)
        try:
            if self.version == "2.0":
                self._instantiate_fmi2(arguments)
            else:
                self._instantiate_fmi3(arguments)
        except FmuError:
            raise
        except Exception as error:
            raise FmuError(f"{opened.path}: instantiation failed: {self.last_message() or error}") from None
        self.c = self.fmu.component

    # ------------------------------------------------------------------ instantiation

    def _record(self, status: int, message) -> None:
        text = message.decode("utf-8", errors="replace") if isinstance(message, bytes) else str(message or "")
        self.messages.append(f"[{_status_name(status)}] {text}")

    def _instantiate_fmi2(self, arguments: dict) -> None:
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            FMU2Model,
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        self.fmu = (FMU2Slave if self.kind == "cs" else FMU2Model)(**arguments)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, category, message:
                                                  self._record(status, message))
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(callbacks))  # formats printf-style messages of other FMUs
        except Exception:
            pass  # without the proxy, messages arrive unformatted but are still recorded
        self.callbacks = callbacks
        self.fmu.instantiate(callbacks=callbacks)
        lib = self.fmu.dll
        pointer, size = ctypes.c_void_p, ctypes.c_size_t
        self.set_real = _lean(lib.fmi2SetReal, pointer, pointer, size, pointer)
        self.get_real = _lean(lib.fmi2GetReal, pointer, pointer, size, pointer)
        self.do_step = (_lean(lib.fmi2DoStep, pointer, ctypes.c_double, ctypes.c_double, ctypes.c_int)
                        if self.kind == "cs" else None)
        address = lambda function: ctypes.cast(function, ctypes.c_void_p).value
        #: The raw fmi2SetReal, fmi2DoStep and fmi2GetReal (Co-Simulation), for a compiled caller.
        self.addresses = ((address(lib.fmi2SetReal), address(lib.fmi2DoStep), address(lib.fmi2GetReal))
                          if self.kind == "cs" else None)
        self.lib = lib  # keeps the library loaded for the prototypes above

    def _instantiate_fmi3(self, arguments: dict) -> None:
        from fmpy.fmi3 import FMU3Slave

        self.fmu = FMU3Slave(**arguments)
        self.fmu.instantiate(logMessage=lambda env, status, category, message: self._record(status, message))
        lib = self.fmu.dll
        set_float, get_float, do_step = lib.fmi3SetFloat64, lib.fmi3GetFloat64, lib.fmi3DoStep
        flags = [ctypes.c_bool() for _ in range(3)]
        last_time = ctypes.c_double()
        references = [ctypes.byref(flag) for flag in flags] + [ctypes.byref(last_time)]
        self.set_real = lambda c, vr, n, values: set_float(c, vr, n, values, n)
        self.get_real = lambda c, vr, n, values: get_float(c, vr, n, values, n)
        self.do_step = lambda c, t, h, no_set_prior: do_step(c, t, h, no_set_prior, *references)
        self.addresses = None  # a compiled caller links FMI 2.0 only
        self.lib = lib

    # ------------------------------------------------------------------ calls

    def last_message(self) -> str:
        return self.messages[-1] if self.messages else ""

    def call(self, name: str, *args):
        """Call an FMPy method, turning a failure into a one-line PlantStepError."""
        try:
            return getattr(self.fmu, name)(*args)
        except Exception as error:
            detail = self.last_message() or str(error)
            raise PlantStepError(f"{self.path.name}: {name} failed: {detail}") from None

    def setup(self, tolerance: float, start_time: float, start: dict[int, float]) -> None:
        """Initialize: experiment, start values (by value reference), then step or continuous-time mode."""
        if self.version == "2.0":
            self.call("setupExperiment", tolerance, start_time)
            self.call("enterInitializationMode")
            if start:
                self.call("setReal", list(start), list(start.values()))
        else:
            self.call("enterInitializationMode", tolerance, start_time)
            if start:
                self.call("setFloat64", list(start), list(start.values()))
        self.call("exitInitializationMode")
        if self.kind == "me":
            needed, _, _, _, time_event, _ = self.fmu.newDiscreteStates()
            while needed:
                needed, _, _, _, time_event, _ = self.fmu.newDiscreteStates()
            if time_event:
                raise FmuError("Model-Exchange-only FMUs with time events are not supported")
            self.fmu.enterContinuousTimeMode()

    def reset(self) -> None:
        self.call("reset")

    def get_values(self, references) -> list[float]:
        """Real values by value reference."""
        return list(self.call("getReal" if self.version == "2.0" else "getFloat64", list(references)))

    def get_state(self):
        return self.call("getFMUState")

    def set_state(self, handle) -> None:
        self.call("setFMUState", handle)

    def free_state(self, handle) -> None:
        self.call("freeFMUState", handle)

    def serialize_state(self, handle) -> bytes:
        return bytes(self.call("serializeFMUState", handle))

    def deserialize_state(self, data: bytes):
        return self.call("deserializeFMUState", bytes(data))

    def free(self) -> None:
        try:
            self.fmu.terminate()
        except Exception:
            pass  # terminating an instance that already failed is allowed to fail
        self.fmu.freeInstance()  # FMPy unloads the library with it
