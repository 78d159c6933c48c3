from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

#: Van de Vusse kinetics in a jacketed CSTR (Klatt & Engell 1998): rate constants 1/h (k3: L/(mol h)),
#: activation temperatures K, reaction enthalpies kJ/mol; rho kg/L, Cp kJ/(kg K), k_w kJ/(h m2 K), A_R m2,
#: V_R L, m_K kg, Cp_K kJ/(kg K).
PARAMETERS = dict(k10=1.287e12, k20=1.287e12, k30=9.043e9, E1=9758.3, E2=9758.3, E3=8560.0, H_AB=4.2, H_BC=-11.0,
                  H_AD=-41.85, rho=0.9342, Cp=3.01, k_w=4032.0, A_R=0.215, V_R=10.0, m_K=5.0, Cp_K=2.0)
STATES = ("C_a", "C_b", "T_R", "T_K")


class VdvCstr2(Fmi2Slave):
    """A four-state, two-input jacketed CSTR (A -> B -> C, 2 A -> D) as an FMI 2.0 Co-Simulation FMU written with
    pythonfmu: time in hours, temperatures in deg C; inputs the feed rate per volume F (1/h) and the jacket heat
    Q_dot (kJ/h); every state starts from a parameter (C_a_start, ...) when initialization ends."""

    author = "cstr-orchestrator tests"
    description = "Van de Vusse CSTR with jacket, states started from parameters (FMI 2.0)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.C_a, self.C_b, self.T_R, self.T_K = 2.14, 1.09, 114.2, 112.9
        self.C_a_start, self.C_b_start, self.T_R_start, self.T_K_start = 2.14, 1.09, 114.2, 112.9
        self.F, self.Q_dot, self.C_a0, self.T_in, self.d_C_b = 14.19, -1113.5, 5.1, 104.9, 0.0
        for name, value in PARAMETERS.items():
            setattr(self, name, value)
        for name in STATES:
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous))
            self.register_variable(Real(f"{name}_start", causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
        for name in ("F", "Q_dot", "C_a0", "T_in", "d_C_b"):
            self.register_variable(Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous))
        for name in PARAMETERS:
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))

    def exit_initialization_mode(self):
        self.C_a, self.C_b, self.T_R, self.T_K = self.C_a_start, self.C_b_start, self.T_R_start, self.T_K_start

    def rhs(self, t, x):
        from math import exp
        C_a, C_b, T_R, T_K = x
        kelvin = T_R + 273.15
        k1, k2 = self.k10 * exp(-self.E1 / kelvin), self.k20 * exp(-self.E2 / kelvin)
        k3 = self.k30 * exp(-self.E3 / kelvin)
        heat = (k1 * C_a * self.H_AB + k2 * C_b * self.H_BC + k3 * C_a ** 2 * self.H_AD) / (self.rho * self.Cp)
        return [self.F * (self.C_a0 - C_a) - k1 * C_a - k3 * C_a ** 2,
                -self.F * C_b + k1 * C_a - k2 * C_b + self.d_C_b,
                self.F * (self.T_in - T_R) + self.k_w * self.A_R / (self.rho * self.Cp * self.V_R) * (T_K - T_R) - heat,
                (self.Q_dot + self.k_w * self.A_R * (T_R - T_K)) / (self.m_K * self.Cp_K)]

    def do_step(self, current_time, step_size):
        from scipy.integrate import solve_ivp
        x = [self.C_a, self.C_b, self.T_R, self.T_K]
        y = solve_ivp(self.rhs, (0.0, step_size), x, method="LSODA", rtol=1e-10, atol=1e-10).y[:, -1]
        self.C_a, self.C_b, self.T_R, self.T_K = (float(v) for v in y)
        return True
