"""A stand-in controller from 'another tool': replays recorded commands (pythonfmu).

Same connected interface as MaglevController (and its two bound parameters), nothing
of its law: at the start it outputs row 0 of resources/commands.csv, after step k
row k + 1.
"""
import csv
import os

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

CORNERS = range(1, 5)


class ReplayController(Fmi2Slave):
    author = "test"
    description = "replays recorded controller commands"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.Ts = 0.001
        self.delay_steps = 0
        self.row = 0
        self.rows = []
        self.now = {}
        self.register_variable(Real("Ts", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Integer("delay_steps", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.inputs = {}
        for stem in ("d_meas", "i_meas"):
            for i in CORNERS:
                self._input(f"{stem}[{i}]", Real)
        self._input("x_meas", Real)
        self._input("x_edge_age", Real)
        for stem, kind in (("u_lev", Real), ("u_prop", Real), ("comm", Integer)):
            for i in CORNERS:
                name = f"{stem}[{i}]"
                self.register_variable(kind(
                    name, causality=Fmi2Causality.output,
                    variability=(Fmi2Variability.continuous if kind is Real
                                 else Fmi2Variability.discrete),
                    getter=lambda n=name, cast=(float if kind is Real else int):
                    cast(self.now.get(n, 0))))

    def _input(self, name, kind):
        self.inputs[name] = 0
        self.register_variable(kind(
            name, causality=Fmi2Causality.input,
            variability=Fmi2Variability.continuous if kind is Real else Fmi2Variability.discrete,
            getter=lambda: self.inputs[name],
            setter=lambda v: self.inputs.__setitem__(name, v)))

    def exit_initialization_mode(self):
        with open(os.path.join(self.resources, "commands.csv")) as f:
            self.rows = list(csv.DictReader(f))
        self.now = self.rows[0]

    def do_step(self, current_time, step_size):
        self.row += 1
        if self.row >= len(self.rows):
            return False
        self.now = self.rows[self.row]
        return True
