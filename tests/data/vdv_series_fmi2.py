from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

#: Van de Vusse kinetics (Klatt & Engell 1998) in two CSTRs in series: the first heated or cooled directly
#: (Q_dot, kJ/h), the second adiabatic and fed by the first; units as in vdv_cstr_fmi2.py.
PARAMETERS = dict(k10=1.287e12, k20=1.287e12, k30=9.043e9, E1=9758.3, E2=9758.3, E3=8560.0, H_AB=4.2, H_BC=-11.0,
                  H_AD=-41.85, rho=0.9342, Cp=3.01, V_R=10.0)
STATES = ("C_a1", "C_b1", "T_1", "C_a2", "C_b2", "T_2")


class VdvSeries2(Fmi2Slave):
    """Six states, two inputs (F per reactor volume, 1/h; Q_dot into the first reactor, kJ/h), FMI 2.0 Co-Simulation
    by pythonfmu, time in hours, every state started from a parameter when initialization ends."""

    author = "cstr-orchestrator tests"
    description = "Two Van de Vusse CSTRs in series, states started from parameters (FMI 2.0)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, value in zip(STATES, (2.0, 1.0, 110.0, 1.2, 1.1, 105.0)):
            setattr(self, name, value)
            setattr(self, f"{name}_start", value)
        self.F, self.Q_dot, self.C_a0, self.T_in = 14.0, -500.0, 5.1, 104.9
        for name, value in PARAMETERS.items():
            setattr(self, name, value)
        for name in STATES:
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous))
            self.register_variable(Real(f"{name}_start", causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
        for name in ("F", "Q_dot", "C_a0", "T_in"):
            self.register_variable(Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous))
        for name in PARAMETERS:
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))

    def exit_initialization_mode(self):
        for name in STATES:
            setattr(self, name, getattr(self, f"{name}_start"))

    def reactor(self, C_a, C_b, T, C_a_in, C_b_in, T_in, heat_in):
        from math import exp
        kelvin = T + 273.15
        k1, k2 = self.k10 * exp(-self.E1 / kelvin), self.k20 * exp(-self.E2 / kelvin)
        k3 = self.k30 * exp(-self.E3 / kelvin)
        heat = (k1 * C_a * self.H_AB + k2 * C_b * self.H_BC + k3 * C_a ** 2 * self.H_AD) / (self.rho * self.Cp)
        return [self.F * (C_a_in - C_a) - k1 * C_a - k3 * C_a ** 2, self.F * (C_b_in - C_b) + k1 * C_a - k2 * C_b,
                self.F * (T_in - T) - heat + heat_in / (self.rho * self.Cp * self.V_R)]

    def rhs(self, t, x):
        C_a1, C_b1, T_1, C_a2, C_b2, T_2 = x
        return (self.reactor(C_a1, C_b1, T_1, self.C_a0, 0.0, self.T_in, self.Q_dot)
                + self.reactor(C_a2, C_b2, T_2, C_a1, C_b1, T_1, 0.0))

    def do_step(self, current_time, step_size):
        from scipy.integrate import solve_ivp
        x = [getattr(self, name) for name in STATES]
        y = solve_ivp(self.rhs, (0.0, step_size), x, method="LSODA", rtol=1e-10, atol=1e-10).y[:, -1]
        for name, value in zip(STATES, y):
            setattr(self, name, float(value))
        return True
