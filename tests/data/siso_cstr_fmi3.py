from pythonfmu3 import Fmi3Slave, Fmi3Causality, Fmi3Variability, Float64


class SisoCstr3(Fmi3Slave):
    """The SISO CSTR (eq. 55) as an FMI 3.0 Co-Simulation FMU written with pythonfmu3 (another tool than ours)."""

    author = "cstr-orchestrator tests"
    description = "SISO CSTR written in Python (FMI 3.0)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.C_R = 0.5
        self.Q = 2500.0
        self.C_0 = 1.0
        self.d_C_R = 0.0
        self.V = 5000.0
        self.k = 2.0
        self.time = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("C_R", causality=Fmi3Causality.output, variability=Fmi3Variability.continuous,
                                       initial="exact", start=0.5))
        self.register_variable(Float64("Q", causality=Fmi3Causality.input, variability=Fmi3Variability.continuous,
                                       start=2500.0))
        self.register_variable(Float64("C_0", causality=Fmi3Causality.input, variability=Fmi3Variability.continuous,
                                       start=1.0))
        self.register_variable(Float64("d_C_R", causality=Fmi3Causality.input, variability=Fmi3Variability.continuous,
                                       start=0.0))
        self.register_variable(Float64("V", causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                                       start=5000.0))
        self.register_variable(Float64("k", causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                                       start=2.0))

    def do_step(self, current_time, step_size):
        from scipy.integrate import solve_ivp
        f = lambda t, x: [self.Q / self.V * (self.C_0 - x[0]) - self.k * x[0] ** 3 + self.d_C_R]
        self.C_R = float(solve_ivp(f, (0, step_size), [self.C_R], method="Radau", rtol=1e-10, atol=1e-12).y[0, -1])
        return True
