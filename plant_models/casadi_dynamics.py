"""The plant's right-hand side f(x, u) as a CasADi function, imported from its FMU.

CasADi's `DaeBuilder` loads the FMU's Model Exchange interface; the function it creates takes
every FMU input, so the spec's feeds are fixed at their values, its disturbances at zero and
its parameters set.  Derivatives are finite differences of the FMU (CasADi's FMU import),
unless the FMU provides directional derivatives.
"""

from __future__ import annotations

import casadi as ca

from .errors import FmuError
from .fmu_archive import open_fmu
from .spec import TIME_UNITS, PlantSpec

__all__ = ["casadi_dynamics"]


def casadi_dynamics(spec: PlantSpec) -> tuple[ca.Function, object]:
    """f(x, u) -> dx/dt of `spec`'s FMU, over the spec's states and manipulated inputs.

    Returns
    -------
    f : casadi.Function
        ``f(x[n_x], u[n_u]) -> dx[n_x]``.
    opened : OpenedFmu
        The extracted FMU the function reads; keep it while `f` is used, ``tempdir.cleanup()`` after.
    """
    from . import ensure_fmu

    opened = open_fmu(ensure_fmu(spec.fmu) if spec.is_builtin() else spec.fmu_file())
    if not opened.has_model_exchange:
        opened.tempdir.cleanup()
        raise FmuError(f"{spec.name}: the MINLP needs f(x, u) from a Model Exchange FMU; this FMU has none")
    dae = ca.DaeBuilder(spec.name, str(opened.unzipdir))
    for name, value in spec.parameters.items():
        dae.set(name, value)
    states, inputs = list(dae.x()), list(dae.u())
    missing = [n for n in spec.state_names if n not in states]
    if missing:
        opened.tempdir.cleanup()
        raise FmuError(f"{spec.name}: states {missing} are not continuous states of the FMU ({', '.join(states)})")
    fmu = dae.create(f"{spec.name}_fmu", ["x", "u"], ["ode"])
    x = ca.MX.sym("x", len(spec.state_names))
    u = ca.MX.sym("u", len(spec.input_names))
    fixed = {feed.name: feed.value for feed in spec.feeds}
    fixed.update({d.name: 0.0 for d in spec.disturbances})
    full_u = []
    for name in inputs:
        if name in spec.input_names:
            full_u.append(u[spec.input_names.index(name)])
        elif name in fixed:
            full_u.append(fixed[name])
        else:
            full_u.append(dae.start(name) if hasattr(dae, "start") else 0.0)
    full_x = ca.vertcat(*[x[spec.state_names.index(n)] for n in states])
    dx = fmu(full_x, ca.vertcat(*full_u))
    ordered = ca.vertcat(*[dx[states.index(n)] for n in spec.state_names]) * TIME_UNITS[spec.time_unit]  # per hour
    return ca.Function(f"{spec.name}_f", [x, u], [ordered], ["x", "u"], ["dx"]), opened
