"""Live: a `cosim.realtime.LiveSession` watched and driven from a browser page.

`serve` runs the page on Bokeh's server in a background thread (its own tornado IOLoop)
and the simulation in the calling thread, which must be the main thread (the master holds
SIGINT there). `LiveServer` is the part that can be started and stopped by itself.

- Access: a one-time token (`secrets.token_urlsafe`) in the page's URL (``?token=...``),
  as Jupyter's. The page's answer sets a cookie with it (HttpOnly, SameSite=Strict,
  named after the port), which the page's websocket then carries. A request of the page,
  its websocket or the server's metadata without the token or that cookie gets 403
  before anything is opened. Only BokehJS's own files (``/static/``) are served without
  it. The page loads nothing from any other address (BokehJS comes from that route).
- The page: plots of the last `WINDOW` seconds of simulated time (gaps, heave, angles,
  feed position and speed, coil currents, powers), thinned to `POINTS_PER_SECOND` and
  refreshed every `REFRESH_MS`; controls that go through ``manipulator.request`` (a
  refusal is shown with its reason); pause, resume, single step, speed factor, stop,
  reset (a new session from the start, when `serve` has a session factory); a status
  line (simulated time, state, factor, "behind real time", lag).
- One driver: the earliest opened page that is still connected drives; any other page
  watches, its controls disabled (and refused if used anyway). When the driver closes,
  the next oldest page drives. Every manipulation is recorded with the source "page".
- A run with no page connected for `GRACE` seconds (after one had connected) is stopped,
  and its result written as any other.
"""
from __future__ import annotations

import asyncio
import logging
import math
import secrets
import threading
import time as clock
import webbrowser
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Union

import numpy as np

from .errors import UsageError

if TYPE_CHECKING:
    from bokeh.document import Document
    from bokeh.server.server import BaseServer
    from tornado.ioloop import IOLoop
    from tornado.web import RequestHandler

    from .master import RunResult
    from .realtime import LiveSession

log = logging.getLogger("cosim")

LOOPBACK = "127.0.0.1"
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
WINDOW = 10.0  # s of simulated time on the plots
POINTS_PER_SECOND = 200  # plotted points per simulated second (the rows in between are not sent)
REFRESH_MS = 250  # ms between the page's updates (10 Hz stalled a 2-core machine's chromium)
GRACE = 5.0  # s without any connected page before the run is stopped
WATCH_MS = 250  # ms between the server's looks at the connections
FACTORS = ("0.1", "0.25", "0.5", "1", "2", "5", "10", "max")

#: the plots: title, axis label, scale from the model's unit to the shown one, variables
PLOTS: tuple[tuple[str, str, float, tuple[str, ...]], ...] = (
    ("air gaps", "gap [mm]", 1e3, ("plant.d[1]", "plant.d[2]", "plant.d[3]", "plant.d[4]")),
    ("heave and angles", "z [mm], angles [mrad]", 1e3,
     ("plant.z", "plant.alpha", "plant.beta", "plant.delta")),
    ("feed", "x [m], v [m/s]", 1.0, ("plant.x", "plant.v_x")),
    ("coil currents", "current [A]", 1.0,
     ("plant.i_meas[1]", "plant.i_meas[2]", "plant.i_meas[3]", "plant.i_meas[4]")),
    ("power", "power [W]", 1.0, ("plant.P_lev", "plant.P_cu_prop", "plant.P_total")),
)
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")

#: Boolean inputs shown as check boxes: variable, label
SWITCHES = (("controller.lev_on", "levitation on"), ("controller.zero_power", "zero-power mode"),
            ("controller.prop_on", "propulsion on"))
#: Real inputs shown as number fields: variable, label, scale to the shown unit, step
NUMBERS = (("plant.payload_mass", "payload mass [kg]", 1.0, 1.0),
           ("plant.payload_x", "payload x [m]", 1.0, 0.05),
           ("plant.payload_y", "payload y [m]", 1.0, 0.05),
           ("controller.z_ref", "z_ref [mm]", 1e3, 0.1),
           ("controller.alpha_ref", "alpha_ref [mrad]", 1e3, 0.1),
           ("controller.beta_ref", "beta_ref [mrad]", 1e3, 0.1),
           ("controller.delta_ref", "delta_ref [mrad]", 1e3, 0.1),
           ("controller.x_ref", "feed target x_ref [m]", 1.0, 0.06))
#: buttons that send number fields: name, label, the fields' variables
SENDS = (("place", "place payload", ("plant.payload_x", "plant.payload_y", "plant.payload_mass")),
         ("references", "step references", ("controller.z_ref", "controller.alpha_ref",
                                            "controller.beta_ref", "controller.delta_ref")),
         ("feed", "go to x_ref", ("controller.x_ref",)))

Sessions = Union["LiveSession", Callable[[], "LiveSession"]]


class LiveError(UsageError):
    """The live page cannot be served as asked (a bad host or port, a port in use)."""


def token_ok(token: str, given: str | None) -> bool:
    """Is ``given`` the server's ``token`` (compared in constant time)?"""
    return given is not None and secrets.compare_digest(token.encode(), given.encode())


def token_auth(token: str, cookie: str) -> Any:
    """A Bokeh `AuthProvider` that answers 403 to a request with neither ``token`` in its
    ``token`` argument nor in the cookie ``cookie``; a request with the argument gets the
    cookie set (for the page's websocket, which carries no query)."""
    from bokeh.server.auth_provider import AuthProvider
    from tornado.web import HTTPError

    def refuse(handler: RequestHandler) -> str:
        raise HTTPError(403, reason="a live page needs its token: open the URL maglev printed")

    async def user(handler: RequestHandler) -> str:
        if token_ok(token, handler.get_argument("token", None)):
            handler.set_cookie(cookie, token, httponly=True, samesite="Strict")
            return "page"
        if token_ok(token, handler.get_cookie(cookie)):
            return "page"
        refuse(handler)
        return ""  # (refuse raised)

    class TokenAuth(AuthProvider):
        @property
        def get_user_async(self) -> Any:
            return user

        @property
        def get_login_url(self) -> Any:
            return refuse
    return TokenAuth()


@dataclass
class Outcome:
    """One session's end: its result and the files `LiveSession.write` wrote (none
    without an output folder)."""

    result: RunResult
    paths: dict[str, Path] = field(default_factory=dict)
    folder: Path | None = None


class LiveServer:
    """The page's server for one live session after another (reset starts the next).

    Parameters
    ----------
    sessions
        A `LiveSession`, or a function returning a new one (needed for reset).
    host, port
        Where to listen; port 0 takes a free one. A host other than the loopback is
        warned about (the token is then all that guards the run).
    token
        The URL's token; default: a new `secrets.token_urlsafe` one.
    grace
        s without any connected page before the run is stopped.
    """

    def __init__(self, sessions: Sessions, *, host: str = LOOPBACK, port: int = 0,
                 token: str | None = None, grace: float = GRACE) -> None:
        from .realtime import LiveSession

        if isinstance(sessions, LiveSession):
            self.factory: Callable[[], LiveSession] | None = None
            self.session = sessions
        else:
            self.factory, self.session = sessions, sessions()
        if not 0 <= port <= 65535:
            raise LiveError(f"port must be 0 (any free one) .. 65535, got {port}")
        if not grace > 0:
            raise LiveError(f"grace must be > 0 s, got {grace}")
        self.host, self.port, self.grace = host, port, grace
        self.token = token or secrets.token_urlsafe(24)
        self.pages: dict[str, LivePage] = {}  # by Bokeh session id, in the order opened
        self.seen_page = threading.Event()  # a page has connected
        self.abandoned = False  # no page for `grace` s: the run was stopped
        self.reset_requested = False
        self.ended = ""  # what the pages show once a session has ended
        self.number = 1  # the session's number (session-N/)
        self._alone_since: float | None = None
        self._loop: IOLoop | None = None
        self._server: BaseServer | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    @property
    def url(self) -> str:
        """The page's address with its token."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/?token={self.token}"

    def start(self) -> str:
        """Start serving in a background thread; return `url`. Raises `LiveError` when the
        address cannot be listened on."""
        if self.host not in LOOPBACK_NAMES:
            log.warning("the live page listens on %s, not only on this machine: anyone who "
                        "reaches it with the token drives the run", self.host)
        ready = threading.Event()
        self._thread = threading.Thread(target=self._serve, args=(ready,), daemon=True,
                                        name="maglev-live-server")
        self._thread.start()
        ready.wait()
        if self._error is not None:
            raise LiveError(f"cannot serve the live page on {self.host}:{self.port}: "
                            f"{self._error}") from None
        return self.url

    def close(self) -> None:
        """Stop the server and its thread (the pages lose their connection)."""
        loop, thread = self._loop, self._thread
        if loop is not None and thread is not None and thread.is_alive():
            loop.add_callback(self._shutdown)
            thread.join(timeout=10)

    def __enter__(self) -> LiveServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _serve(self, ready: threading.Event) -> None:
        """The server thread: its own event loop, the server, the connection watch."""
        from tornado.ioloop import IOLoop, PeriodicCallback

        asyncio.set_event_loop(asyncio.new_event_loop())
        loop = IOLoop.current()
        try:
            self._server = self._make_server(loop)
        except Exception as error:  # an address in use, a host that does not resolve
            self._error = error
            ready.set()
            loop.close(all_fds=True)
            return
        self._server.start()
        PeriodicCallback(self._watch, WATCH_MS).start()
        self._loop = loop
        ready.set()
        loop.start()
        loop.close(all_fds=True)

    def _make_server(self, loop: IOLoop) -> BaseServer:
        """Bokeh's server on this thread's loop, listening on `host`:`port` (port 0: the
        port the system gives, then written back to `port`)."""
        from bokeh.application import Application
        from bokeh.application.handlers.function import FunctionHandler
        from bokeh.server.server import BaseServer
        from bokeh.server.tornado import BokehTornado
        from bokeh.server.util import bind_sockets
        from tornado.httpserver import HTTPServer

        sockets, self.port = bind_sockets(self.host, self.port)
        origins = ["*"] if self.host in ("", "0.0.0.0", "::") else [
            f"{name}:{self.port}" for name in dict.fromkeys((self.host, *LOOPBACK_NAMES[:2]))]
        app = BokehTornado({"/": Application(FunctionHandler(self._open_page))},
                           extra_websocket_origins=origins,
                           auth_provider=token_auth(self.token, f"maglev-live-{self.port}"),
                           check_unused_sessions_milliseconds=1000,
                           unused_session_lifetime_milliseconds=2000,
                           stats_log_frequency_milliseconds=3_600_000,
                           use_index=False, redirect_root=False)
        http = HTTPServer(app)
        http.add_sockets(sockets)
        return BaseServer(loop, app, http)

    def _shutdown(self) -> None:
        assert self._server is not None and self._loop is not None
        self._server.stop(wait=False)
        self._server.unlisten()
        self._loop.stop()

    def _open_page(self, doc: Document) -> None:
        """A new page (a browser's request): its document, kept until Bokeh discards it."""
        page = LivePage(self, doc)
        self.pages[page.id] = page
        doc.on_session_destroyed(self._close_page)

    def _close_page(self, context: Any) -> None:
        """Forget a page Bokeh has discarded (its connection closed a while ago)."""
        self.pages.pop(context.id, None)

    def connected(self) -> list[str]:
        """The ids of the pages whose websocket is open, oldest first (server thread)."""
        if self._server is None:
            return []
        counts: dict[str, int] = {str(s.id): s.connection_count
                                  for s in self._server.get_sessions("/")}
        return [page for page in self.pages if counts.get(page, 0) > 0]

    def driver(self) -> str | None:
        """The id of the page that drives: the oldest connected one (server thread)."""
        connected = self.connected()
        return connected[0] if connected else None

    def _watch(self) -> None:
        """Every `WATCH_MS`: note the first page; stop a run left without one for `grace`."""
        if self.connected():
            self.seen_page.set()
            self._alone_since = None
            return
        if not self.seen_page.is_set() or self.abandoned:
            return
        now = clock.monotonic()
        self._alone_since = self._alone_since or now
        if now - self._alone_since > self.grace:
            self.abandoned = True
            self.session.stop(f"no page connected for {self.grace:g} s")

    def reset(self) -> str:
        """Stop this session; the next one starts from the beginning. Returns what
        happened, or raises `LiveError` without a session factory."""
        if self.factory is None:
            raise LiveError("reset needs a session factory: this page serves one session")
        self.reset_requested = True
        self.session.stop("reset from the page")
        return "reset: a new session starts from the beginning"

    def wait_for_page(self, timeout: float | None = None) -> bool:
        """Wait until a page has connected (or ``timeout`` s); Ctrl-C interrupts."""
        end = None if timeout is None else clock.monotonic() + timeout
        while not self.seen_page.wait(0.2):
            if end is not None and clock.monotonic() > end:
                return False
        return True

    def run(self, out: Path | None = None) -> list[Outcome]:
        """Run the session, then one new session after each reset, in this thread (the
        main thread); each writes into ``out``/session-N/ when ``out`` is given."""
        outcomes = []
        while True:
            result = self.session.run()
            folder = None if out is None else out / f"session-{self.number}"
            paths = {} if folder is None else self.session.write(folder)
            outcomes.append(Outcome(result, paths, folder))
            where = f"; results in {folder}" if folder else ""
            self.ended = f"session {self.number} ended: {result.status} {result.message}{where}"
            if not self.reset_requested or self.abandoned or result.status == "interrupted":
                return outcomes
            assert self.factory is not None
            self.reset_requested = False
            self.number += 1
            self.session = self.factory()


class LivePage:
    """One browser page (a Bokeh document) of a `LiveServer`: its plots, controls and
    status line, refreshed every `REFRESH_MS` in the server's thread."""

    def __init__(self, server: LiveServer, doc: Document) -> None:
        from bokeh.models import ColumnDataSource
        from bokeh.models.widgets import Div

        self.server = server
        self.id: str = doc.session_context.id if doc.session_context else ""
        self.session: LiveSession | None = None
        self.since, self.last_bin, self.time = 0, -1, math.nan
        self.driving: bool | None = None
        names = server.session.names
        #: plotted column key -> (index in the session's rows, scale)
        self.columns = {f"c{names.index(v)}": (names.index(v), scale)
                        for _, _, scale, variables in PLOTS for v in variables if v in names}
        self.source = ColumnDataSource({"time": [], **{k: [] for k in self.columns}},
                                       name="live-data")
        self.status = Div(name="status", text="starting", width=1100, height=22)
        self.message = Div(name="message", text="", width=1100, height=22)
        self.controls: list[Any] = []
        self.fields: dict[str, Any] = {}
        doc.title = "maglev live"
        doc.add_root(self._layout())
        self.update()
        doc.add_periodic_callback(self.update, REFRESH_MS)

    def _layout(self) -> Any:
        """The status and message lines above the controls and the plots."""
        from bokeh.layouts import column, gridplot, row

        return column(self.status, self.message,
                      row(column(*self._controls(), width=260), gridplot(
                          self._figures(), ncols=2, width=440, height=210,
                          toolbar_location=None)))

    def _figures(self) -> list[Any]:
        """One figure per `PLOTS` entry with the session's variables, sharing a time axis
        that follows the newest `WINDOW` seconds."""
        from bokeh.models import DataRange1d
        from bokeh.models.annotations import Legend
        from bokeh.plotting import figure

        names = self.server.session.names
        window = DataRange1d(follow="end", follow_interval=WINDOW, range_padding=0)
        figures = []
        for title, label, _, variables in PLOTS:
            shown = [v for v in variables if v in names]
            if not shown:
                continue
            fig = figure(title=title, x_range=window, x_axis_label="time [s]",
                         y_axis_label=label, output_backend="canvas", tools="")
            items: list[Any] = [(v, [fig.line("time", f"c{names.index(v)}", source=self.source,
                                   color=COLORS[k % len(COLORS)], line_width=1.5)])
                     for k, v in enumerate(shown)]
            if len(items) > 1:
                fig.add_layout(Legend(items=items, location="top_left", orientation="horizontal",
                                      label_text_font_size="8pt", spacing=2), "above")
            figures.append(fig)
        return figures

    def _controls(self) -> list[Any]:
        """The widgets: switches, number fields with their send buttons, pacing."""
        from bokeh.models.widgets import Div

        widgets = [Div(text="<b>inputs</b>"), *self._inputs(), Div(text="<b>run</b>"),
                   *self._pacing()]
        self.controls = [w for w in widgets if not isinstance(w, Div)]
        return widgets

    def _inputs(self) -> list[Any]:
        """Check boxes of the Boolean inputs; number fields with the buttons that send them."""
        from bokeh.models.widgets import Button, Checkbox, Spinner

        session = self.server.session
        inputs = {entry["name"]: entry for entry in session.manipulator.controllable()}
        widgets: list[Any] = []
        for variable, label in SWITCHES:
            if variable in inputs:
                box = Checkbox(label=label, active=bool(session.initial_value(variable)),
                               name=variable, css_classes=["maglev-switch"])
                box.on_change("active", self._switched(variable))
                widgets.append(box)
        for variable, label, scale, step in NUMBERS:
            if variable in inputs:
                start = float(session.initial_value(variable)) * scale
                if variable == "plant.payload_mass":
                    start = 20.0  # what the place button puts on: a suitcase
                self.fields[variable] = Spinner(
                    title=label, value=start, step=step, name=variable, width=200, mode="float",
                    css_classes=["maglev-field", variable.replace(".", "-")])
        for name, label, variables in SENDS:
            shown = [self.fields[v] for v in variables if v in self.fields]
            if not shown:
                continue
            button = Button(label=label, name=name, css_classes=[f"maglev-{name}"])
            button.on_click(self._sender(variables))
            widgets += [*shown, button]
            if name == "place":
                remove = Button(label="remove payload", name="remove",
                                css_classes=["maglev-remove"])
                remove.on_click(self._remove)
                widgets.append(remove)
        return widgets

    def _pacing(self) -> list[Any]:
        """The speed menu and the buttons pause, resume, step, stop, reset."""
        from bokeh.models.widgets import Button, Select

        options: list[Any] = list(FACTORS)
        factor = Select(title="speed (x real time)", options=options,
                        value=_factor_text(self.server.session.pacer.factor), name="factor")
        factor.on_change("value", lambda attr, old, new: self.pace("factor", new))
        widgets: list[Any] = [factor]
        for action in ("pause", "resume", "step", "stop", "reset"):
            button = Button(label=action, name=action, css_classes=[f"maglev-{action}"],
                            button_type="danger" if action == "stop" else "default")
            button.on_click(lambda action=action: self.pace(action))
            widgets.append(button)
        return widgets

    def _remove(self) -> None:
        """The remove button: no payload from the next communication point."""
        self.request("plant.payload_mass", 0.0)

    def _switched(self, variable: str) -> Callable[[str, Any, Any], None]:
        def changed(attr: str, old: Any, new: Any) -> None:
            self.request(variable, bool(new))
        return changed

    def _sender(self, variables: tuple[str, ...]) -> Callable[[], None]:
        """What a send button does: request each of its fields' values (in model units)."""
        def send() -> None:
            said = []
            for variable in variables:
                if variable in self.fields:
                    scale = next(s for v, _, s, _ in NUMBERS if v == variable)
                    value = self.fields[variable].value
                    said.append(self.request(variable, None if value is None else value / scale))
            if all(said):
                self.say(", ".join(said) + " from the next communication point")
        return send

    def request(self, variable: str, value: Any) -> str:
        """Ask the session's manipulator for ``variable`` = ``value`` (model units); say
        what happens on the page. Returns "variable = value" as held, or "" when refused."""
        from .realtime import ManipulationError

        refusal = self._refusal() or ("" if value is not None else f"{variable}: no value given")
        if not refusal:
            try:
                held = self.server.session.manipulator.request(variable, value, source="page")
            except ManipulationError as error:
                refusal = str(error)
        if refusal:
            self.say(refusal, error=True)
            return ""
        shown = str(held).lower() if isinstance(held, bool) else f"{held:g}"
        self.say(f"{variable} = {shown} from the next communication point")
        return f"{variable} = {shown}"

    def _refusal(self) -> str:
        """Why this page may not drive now, or ""."""
        if self.server.driver() != self.id:
            return "this page watches: another page drives the run (the first one opened)"
        if self.server.session.state == "ended":
            return "the run has ended"
        return ""

    def pace(self, action: str, value: str = "") -> None:
        """Pause, resume, single step, speed factor, stop or reset, said on the page."""
        refusal = self._refusal()
        if refusal:
            self.say(refusal, error=True)
            return
        session = self.server.session
        pacer = session.pacer
        try:
            if action == "factor":
                pacer.set_factor(math.inf if value == "max" else float(value))
                text = f"speed: {value} x real time"
            elif action == "stop":
                session.stop("stopped from the page")
                text = "stopping: the result is written"
            elif action == "reset":
                text = self.server.reset()
            else:
                getattr(pacer, {"step": "step_once"}.get(action, action))()
                text = {"pause": "paused", "resume": "running", "step": "one step"}[action]
        except ValueError as error:  # UsageError, a bad factor
            self.say(f"{action}: {error}", error=True)
            return
        self.say(text)

    def say(self, text: str, error: bool = False) -> str:
        """Show ``text`` on the page's message line (red for a refusal); return it."""
        from html import escape

        style = "color:#b00020;font-weight:bold" if error else "color:#1b5e20"
        self.message.text = f'<span style="{style}">{"refused: " if error else ""}{escape(text)}</span>'
        return text

    def update(self) -> None:
        """Stream the rows recorded since the last update, thinned; refresh the status
        and whether this page drives."""
        session = self.server.session
        if session is not self.session:  # the first update, or a reset
            self.session, self.since, self.last_bin = session, 0, -1
            self.source.data = {key: [] for key in self.source.data}
        rows, block = session.snapshot(self.since)
        self.since = rows
        if len(block):
            self.time = float(block[-1, 0])
            self._stream(block)
        self.status.text = status_line(session, self.time, self.server.ended
                                       if session.state == "ended" else "")
        driving = self.server.driver() == self.id
        if driving != self.driving:
            self.driving = driving
            for widget in self.controls:
                widget.disabled = not driving

    def _stream(self, block: np.ndarray) -> None:
        """Send the block's rows that start a new 1/`POINTS_PER_SECOND` s bin."""
        bins = np.floor(block[:, 0] * POINTS_PER_SECOND + 1e-9).astype(np.int64)
        keep = np.concatenate(([bins[0] > self.last_bin], bins[1:] > bins[:-1]))
        self.last_bin = int(bins[-1])
        rows = block[keep]
        if len(rows):
            data: dict[str, Any] = {"time": rows[:, 0]}
            data.update({key: rows[:, index] * scale
                         for key, (index, scale) in self.columns.items()})
            self.source.stream(data, rollover=int(1.5 * WINDOW * POINTS_PER_SECOND))


def _factor_text(factor: float) -> str:
    """The speed menu's entry for ``factor`` (x real time)."""
    return "max" if math.isinf(factor) else f"{factor:g}"


def status_line(session: LiveSession, time: float, ended: str = "") -> str:
    """The page's status line: simulated time (s), state, factor, lag (ms), overruns."""
    stats = session.pacer.stats()

    def ms(key: str) -> str:
        return "-" if math.isnan(stats[key]) else f"{stats[key] * 1e3:.1f}"
    at = "-" if math.isnan(time) else f"{time:.3f}"
    parts = [f"<b>t = {at} s</b>", session.state, f"{_factor_text(stats['factor'])} x real time",
             f"lag p50 {ms('lag_p50')} ms, p95 {ms('lag_p95')} ms, max {ms('lag_max')} ms",
             f"overruns {stats['overruns']}"]
    if session.pacer.behind:
        parts.append('<span style="color:#b00020"><b>behind real time</b></span>')
    if ended:
        parts.append(ended)
    return " | ".join(parts)


def serve(sessions: Sessions, out: Path | None = None, *, host: str = LOOPBACK, port: int = 0,
          token: str | None = None, open_browser: bool = True, grace: float = GRACE,
          announce: Callable[[str], Any] = print) -> list[Outcome]:
    """Serve the live page and run the session(s) in this (the main) thread.

    Parameters
    ----------
    sessions
        A `LiveSession`, or a function returning a new one (the page's reset needs it).
    out
        Folder of the results: session N writes ``out``/session-N/ (`LiveSession.write`);
        None writes nothing.
    host, port, token, grace
        As `LiveServer`'s.
    open_browser
        Open the page in the default browser.
    announce
        Called with the page's URL (with its token) once the server listens.

    Returns
    -------
    list of Outcome
        Each session's result and files, in order. The run starts when the first page
        connects; Ctrl-C before that raises KeyboardInterrupt with nothing run.
    """
    with LiveServer(sessions, host=host, port=port, token=token, grace=grace) as server:
        announce(server.url)
        if open_browser:
            webbrowser.open(server.url)
        server.wait_for_page()
        outcomes = server.run(out)
        clock.sleep(2 * REFRESH_MS / 1e3)  # the pages show how it ended
    return outcomes
