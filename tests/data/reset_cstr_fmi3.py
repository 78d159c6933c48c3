from pythonfmu3 import Fmi3Slave, Fmi3Causality, Fmi3Variability, Float64
from pythonfmu3.unit import Unit


class ResetCstr3(Fmi3Slave):
    """The SISO CSTR (eq. 55) as FMUs of other tools often are: its time is in minutes (the flow Q
    stays in L/h), and its state starts from the parameter C_R0 when initialization ends (a value
    written to C_R before is lost)."""

    author = "cstr-orchestrator tests"
    description = "SISO CSTR whose state starts from a parameter (FMI 3.0)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.C_R, self.C_R0, self.Q, self.C_0, self.d_C_R, self.V, self.k = 0.5, 0.5, 2500.0, 1.0, 0.0, 5000.0, 2.0
        self.time = 0.0
        self.register_units([Unit("min")])
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous,
                                       unit="min"))
        self.register_variable(Float64("C_R", causality=Fmi3Causality.output, variability=Fmi3Variability.continuous,
                                       initial="exact", start=0.5))
        self.register_variable(Float64("C_R0", causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                                       start=0.5))
        for name, start in (("Q", 2500.0), ("C_0", 1.0), ("d_C_R", 0.0)):
            self.register_variable(Float64(name, causality=Fmi3Causality.input, variability=Fmi3Variability.continuous,
                                           start=start))
        self.register_variable(Float64("V", causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                                       start=5000.0))
        self.register_variable(Float64("k", causality=Fmi3Causality.parameter, variability=Fmi3Variability.tunable,
                                       start=2.0))  # the rate constant may change during a run (catalyst decay)

    def exit_initialization_mode(self):
        self.C_R = self.C_R0

    def do_step(self, current_time, step_size):
        from scipy.integrate import solve_ivp
        f = lambda t, x: [(self.Q / self.V * (self.C_0 - x[0]) - self.k * x[0] ** 3 + self.d_C_R) / 60.0]  # per minute
        self.C_R = float(solve_ivp(f, (0, step_size), [self.C_R], method="Radau", rtol=1e-10, atol=1e-12).y[0, -1])
        return True
