from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

#: Free-radical polymerization of methyl methacrylate in an isothermal CSTR (Maner, Doyle, Ogunnaike & Pearson,
#: Automatica 32 (1996) 1285; Silva-Beard & Flores-Tlacuahuac, Ind. Eng. Chem. Res. 38 (1999) 4790): rate constants
#: in m3/(kmol h) (k_I: 1/h), F and the initiator flow F_I in m3/h, V in m3, concentrations in kmol/m3, M_m kg/kmol.
PARAMETERS = dict(k_p=2.4952e6, k_fm=2.4522e3, k_I=1.0225e-1, k_Td=1.0930e11, k_Tc=1.3281e10, f_star=0.58, F=1.0,
                  V=0.1, M_m=100.12)
STATES = ("C_m", "C_I", "D0", "D1")
START = (5.50677, 0.132906, 0.0019752, 49.3818)


class PolymerCstr2(Fmi2Slave):
    """Four states spanning five orders of magnitude (monomer C_m, initiator C_I, the zeroth and first moments D0, D1
    of the dead polymer), one manipulated input (the initiator flow F_I), FMI 2.0 Co-Simulation by pythonfmu, time
    in hours; every state starts from a parameter when initialization ends. The number-average molecular weight
    MW = D1 / D0 (kg/kmol) is a computed output: no state of its own, no start parameter."""

    author = "cstr-orchestrator tests"
    description = "MMA polymerization CSTR, grades by molecular weight (FMI 2.0)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, value in zip(STATES, START):
            setattr(self, name, value)
            setattr(self, f"{name}_start", value)
        self.F_I, self.C_m_in, self.C_I_in = 0.016783, 6.0, 8.0
        for name, value in PARAMETERS.items():
            setattr(self, name, value)
        for name in STATES:
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous))
            self.register_variable(Real(f"{name}_start", causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
        self.register_variable(Real("MW", causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                    getter=lambda: self.D1 / self.D0))
        for name in ("F_I", "C_m_in", "C_I_in"):
            self.register_variable(Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous))
        for name in PARAMETERS:
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))

    def exit_initialization_mode(self):
        for name in STATES:
            setattr(self, name, getattr(self, f"{name}_start"))

    def rhs(self, t, x):
        from math import sqrt
        C_m, C_I, D0, D1 = x
        P0 = sqrt(2 * self.f_star * max(C_I, 0.0) * self.k_I / (self.k_Td + self.k_Tc))
        dilution = self.F / self.V
        return [-(self.k_p + self.k_fm) * C_m * P0 + dilution * (self.C_m_in - C_m),
                -self.k_I * C_I + (self.F_I * self.C_I_in - self.F * C_I) / self.V,
                (0.5 * self.k_Tc + self.k_Td) * P0 ** 2 + self.k_fm * C_m * P0 - dilution * D0,
                self.M_m * (self.k_p + self.k_fm) * C_m * P0 - dilution * D1]

    def do_step(self, current_time, step_size):
        from scipy.integrate import solve_ivp
        x = [getattr(self, name) for name in STATES]
        y = solve_ivp(self.rhs, (0.0, step_size), x, method="LSODA", rtol=1e-10, atol=1e-13).y[:, -1]
        for name, value in zip(STATES, y):
            setattr(self, name, float(value))
        return True
