from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class ResetCstr2(Fmi2Slave):
    """The SISO CSTR (eq. 55) as an FMI 2.0 Co-Simulation FMU written with pythonfmu: its time is in
    seconds (the flow Q stays in L/h), and its state starts from the parameter C_R_start when
    initialization ends."""

    author = "cstr-orchestrator tests"
    description = "SISO CSTR in seconds whose state starts from a parameter (FMI 2.0)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.C_R, self.C_R_start, self.Q, self.C_0, self.d_C_R, self.V, self.k = 0.5, 0.5, 2500.0, 1.0, 0.0, 5000.0, 2.0
        self.register_variable(Real("C_R", causality=Fmi2Causality.output, variability=Fmi2Variability.continuous))
        self.register_variable(Real("C_R_start", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        for name in ("Q", "C_0", "d_C_R"):
            self.register_variable(Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous))
        for name in ("V", "k"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))

    def exit_initialization_mode(self):
        self.C_R = self.C_R_start

    def do_step(self, current_time, step_size):
        from scipy.integrate import solve_ivp
        f = lambda t, x: [(self.Q / self.V * (self.C_0 - x[0]) - self.k * x[0] ** 3 + self.d_C_R) / 3600.0]  # per s
        self.C_R = float(solve_ivp(f, (0, step_size), [self.C_R], method="Radau", rtol=1e-10, atol=1e-12).y[0, -1])
        return True
