"""A test controller with a known answer: a discrete PD law on the sample it is given,
c_k = -(kp y_k + kd (y_k - y_{k-1}) / h), computed in each step from its input."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class LoopPD(Fmi2Slave):
    author = "maglev-cosim tests"
    description = "discrete PD controller"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.kp = 400.0
        self.kd = 30.0
        self.y = 0.0
        self.c = 0.0
        self.y_last = 0.0
        for name in ("kp", "kd"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
        self.register_variable(Real("y", causality=Fmi2Causality.input))
        self.register_variable(Real("c", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.c = -(self.kp * self.y + self.kd * (self.y - self.y_last) / step_size)
        self.y_last = self.y
        return True
