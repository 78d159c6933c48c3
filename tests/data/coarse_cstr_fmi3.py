from pythonfmu3 import Fmi3Slave, Fmi3Causality, Fmi3Variability, Float64


class CoarseCstr3(Fmi3Slave):
    """The SISO CSTR (eq. 55) with a fault some FMUs have: every step integrates at least 0.001 h,
    however short the step asked for (a fixed internal step)."""

    author = "cstr-orchestrator tests"
    description = "SISO CSTR with a minimum internal step (FMI 3.0)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.C_R, self.Q, self.C_0, self.d_C_R, self.V, self.k = 0.5, 2500.0, 1.0, 0.0, 5000.0, 2.0
        self.time = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("C_R", causality=Fmi3Causality.output, variability=Fmi3Variability.continuous,
                                       initial="exact", start=0.5))
        for name, start in (("Q", 2500.0), ("C_0", 1.0), ("d_C_R", 0.0)):
            self.register_variable(Float64(name, causality=Fmi3Causality.input, variability=Fmi3Variability.continuous,
                                           start=start))
        for name, start in (("V", 5000.0), ("k", 2.0)):
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                                           start=start))

    def do_step(self, current_time, step_size):
        from scipy.integrate import solve_ivp
        f = lambda t, x: [self.Q / self.V * (self.C_0 - x[0]) - self.k * x[0] ** 3 + self.d_C_R]
        span = max(step_size, 1e-3)
        self.C_R = float(solve_ivp(f, (0, span), [self.C_R], method="Radau", rtol=1e-10, atol=1e-12).y[0, -1])
        return True
