"""How the components exchange values and step: `Exchange`, `initialize`, and
`Scheduled`, which makes the calls of an algorithm's communication step
(`cosim.wiring.schedule`: Gauss-Seidel or Jacobi).

- `Exchange` holds the values last read from each component and, per component, the
  calls that read its outputs and set its inputs (connections, then scenario tables).
  A master part may modify what a connection passes (`Exchange.modify`: the value set
  on a connected input is ``function(t, value read from its source)``), as libcosim's
  input modifiers do; an excitation added at a loop's summing point is one.
- `initialize`: parameters and scenario inputs in initialization mode; each component
  leaves initialization in system order and its outputs are passed to the connected
  inputs at once, so later components start from their predecessors' initial outputs.
  Before the first step all outputs are passed on.
- Gauss-Seidel: components step in system order, each on the newest outputs of the
  others (a component after its source sees the source's outputs of t_{k+1}, so a
  controller after the plant acts on the plant's outputs of the same communication
  point; one before it lags one step). Jacobi: all inputs are taken at t_k, then all
  components step; every connection lags one step (what libcosim does).

Components need only what `cosim.fmu.Component` offers: ``reader(type, refs)``,
``writer(type, refs)``, ``stepper()``, ``set(values by name)``, and for `initialize`
the life-cycle calls.
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

from .observers import Observer
from .wiring import CAST, DO_STEP, GET, NUMERIC, SET, ConfigurationError, Plan, schedule


class Exchange:
    """The values passed between components (see the module docstring)."""

    def __init__(self, plan: Plan, components: dict[str, Any],
                 observers: Sequence[Observer] = ()) -> None:
        self.plan, self.components = plan, components
        #: per component and type, the values of ``plan.out_refs`` read last
        self.values: dict[str, dict[str, list]] = {c: {t: [] for t in NUMERIC}
                                                   for c in plan.order}

        self.observers = observers
        #: per component and type: a reader of all outputs read, and one of those the
        #: connections need (a prefix of the list, read between recorded points)
        self.readers: dict[str, list] = {c: [] for c in plan.order}
        self.link_readers: dict[str, list] = {c: [] for c in plan.order}
        #: per component, the types it has inputs of: (type, writer, links, tables, cast)
        self.fed: dict[str, list] = {c: [] for c in plan.order}
        for c in plan.order:
            component = components[c]
            for t, refs in plan.out_refs[c].items():
                if refs:
                    self.readers[c].append((t, self._hooked(c, "get", component.reader(t, refs))))
                linked = plan.linked[c][t]
                if linked:
                    self.link_readers[c].append(
                        (t, self._hooked(c, "get", component.reader(t, refs[:linked]))))
            for t in NUMERIC:
                links, tables = plan.inputs[c][t], plan.tables[c][t]
                if links or tables:
                    write = component.writer(t, [ref for ref, _, _ in links]
                                             + [ref for ref, _ in tables])
                    self.fed[c].append((t, self._hooked(c, "set", write),
                                        [(src, i) for _, src, i in links],
                                        [table for _, table in tables], CAST[t]))
        self.steppers = {c: self._hooked(c, "doStep", components[c].stepper())
                         for c in plan.order}
        #: per component and type: (position among its connected inputs, function)
        self.modifiers: dict[tuple[str, str], list[tuple[int, Callable]]] = {}

    def modify(self, component: str, variable: str,
               function: Callable[[float, Any], Any]) -> None:
        """From now on the connected input ``component.variable`` is set to
        ``function(t, value)`` of the value its connection passes at time t (s)."""
        var = self.components[component].variables[variable]
        links = self.plan.inputs[component][var.type]
        position = next((k for k, (ref, _, _) in enumerate(links)
                         if ref == var.valueReference), None)
        if position is None:
            raise ConfigurationError(f"{component}.{variable} is not a connected input: "
                                     f"only what a connection passes can be modified")
        self.modifiers.setdefault((component, var.type), []).append((position, function))

    def _hooked(self, comp: str, call: str, function: Callable) -> Callable:
        """``function`` as the observers wrap it."""
        for observer in self.observers:
            function = observer.wrap(comp, call, function)
        return function

    def reader(self, comp: str, everything: bool = True) -> Callable[[], None]:
        """Read comp's outputs: all of them, or only those connections need."""
        readers, values = (self.readers if everything else self.link_readers)[comp], self.values

        def read() -> None:
            for type_, reader in readers:
                values[comp][type_] = reader()
        return read

    def feeder(self, comp: str) -> Callable[[float], None]:
        """Set comp's inputs at time t: its sources' outputs and its tables at t."""
        fed, values = self.fed[comp], self.values
        modifiers = [self.modifiers.get((comp, type_), []) for type_, *_ in fed]
        if not any(modifiers):
            def feed(t: float) -> None:
                for type_, write, links, tables, cast in fed:
                    write([values[src][type_][i] for src, i in links]
                          + [cast(table.at(t)) for table in tables])
            return feed

        def modified_feed(t: float) -> None:
            for (type_, write, links, tables, cast), modify in zip(fed, modifiers):
                passed = [values[src][type_][i] for src, i in links]
                for position, function in modify:
                    passed[position] = cast(function(t, passed[position]))
                write(passed + [cast(table.at(t)) for table in tables])
        return modified_feed

    def feed_initial(self, comp: str, t: float, ready: list[str]) -> None:
        """During initialization: set comp's inputs by name from the sources already
        initialized (``ready``) and from its tables at t."""
        plan = self.plan
        names = {(v.type, v.valueReference): v.name
                 for v in self.components[comp].variables.values()}
        for type_ in NUMERIC:
            links, tables = plan.inputs[comp][type_], plan.tables[comp][type_]
            self.components[comp].set(
                {names[type_, ref]: self.values[src][type_][i] for ref, src, i in links
                 if src in ready}
                | {names[type_, ref]: CAST[type_](table.at(t)) for ref, table in tables})


def initialize(exchange: Exchange, start_values: dict[str, dict[str, Any]], t0: float,
               stop: float, check: Callable[[], None]) -> None:
    """Instantiate, set the start values, leave initialization in system order (each
    component on its predecessors' initial outputs), then pass all outputs on.
    ``check()`` runs before each component's calls (it raises to stop)."""
    components, order = exchange.components, exchange.plan.order
    for comp in order:
        check()
        if not components[comp].instantiated:
            components[comp].instantiate()
    for comp in order:
        check()
        components[comp].setup(t0, stop)
        components[comp].set(start_values[comp])
    ready: list[str] = []
    for comp in order:
        check()
        exchange.feed_initial(comp, t0, ready)
        components[comp].exit_initialization()
        exchange.reader(comp)()
        ready.append(comp)
    for comp in order:
        exchange.feeder(comp)(t0)


class Scheduled:
    """One communication step as `cosim.wiring.schedule` has it for the algorithm, each
    call through the exchange (so observers and manipulators see every call)."""

    def __init__(self, exchange: Exchange, algorithm: str) -> None:
        #: per call: its kind and function (for a get: all outputs, then those connected)
        self.calls: list[tuple[int, Callable[..., None], Callable[..., None]]] = []
        for c, call in schedule(algorithm, exchange.plan.order):
            if call == GET:
                self.calls.append((call, exchange.reader(c), exchange.reader(c, everything=False)))
            else:
                make = exchange.feeder(c) if call == SET else exchange.steppers[c]
                self.calls.append((call, make, make))

    def step(self, t: float, h: float, recorded: bool) -> None:
        for call, make, read_links in self.calls:
            if call == SET:
                make(t)
            elif call == DO_STEP:
                make(t, h)
            else:
                (make if recorded else read_links)()
