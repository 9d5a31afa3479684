"""A test plant with a known answer: a double integrator y'' = gain u, exact over each
communication step with u held (the ZOH discretization), at rest at y = 0."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class LoopPlant(Fmi2Slave):
    author = "maglev-cosim tests"
    description = "double integrator y'' = gain u"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.gain = 1.0
        self.u = 0.0
        self.y = 0.0
        self.v = 0.0
        self.register_variable(Real("gain", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Real("v", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        a = self.gain * self.u
        self.y += self.v * step_size + 0.5 * a * step_size ** 2
        self.v += a * step_size
        return True
