"""The live page (`cosim.live`): only a request with the page's token gets in (403 for the
page and its websocket without it); the page's controls go through the session's
manipulator and show a refusal with its reason; a page that watches cannot drive; and a
real headless chromium opens the page, sees the plots move, places a 20 kg payload, sees
the gaps respond, stops the run, and the written result holds the payload at the time it
was placed. With MAGLEV_SCREENSHOT=1 the browser test writes report/live_page.png."""
from __future__ import annotations

import contextlib
import html
import http.client
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

pytest.importorskip("bokeh", reason="the live page needs the live extra (bokeh)")

from cosim import live  # noqa: E402
from cosim.realtime import LiveSession  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CHROMEDRIVER = Path("/usr/bin/chromedriver")
GAPS = ("plant.d[1]", "plant.d[2]", "plant.d[3]", "plant.d[4]")


def get(server: live.LiveServer, path: str, headers: dict[str, str] | None = None
        ) -> http.client.HTTPResponse:
    """A GET of ``path`` on the live server (read whole)."""
    connection = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
    connection.request("GET", path, headers=headers or {})
    response = connection.getresponse()
    response.read()
    connection.close()
    return response


def shown(div: Any) -> str:
    """The text a Div shows (its HTML without tags, entities read)."""
    return html.unescape(re.sub(r"<[^>]+>", "", div.text))


def websocket_headers(server: live.LiveServer, **extra: str) -> dict[str, str]:
    """The headers of a browser's websocket upgrade to the page's server."""
    return {"Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
            "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==",
            "Origin": f"http://127.0.0.1:{server.port}", **extra}


@pytest.fixture
def session(product_system: Path) -> LiveSession:
    """A live session of the product system (loaded, not run)."""
    return LiveSession("live", factor=1.0, stop_time=30.0)


@pytest.mark.slow  # reads the FMUs' model descriptions; about 1 s
def test_only_a_request_with_the_token_gets_the_page_or_its_websocket(session) -> None:
    with live.LiveServer(session) as server:
        assert server.url == f"http://127.0.0.1:{server.port}/?token={server.token}"
        assert len(server.token) >= 32 and server.port > 0
        assert get(server, "/").status == 403
        wrong = server.token[:-1] + ("y" if server.token.endswith("x") else "x")
        assert get(server, "/?token=" + wrong).status == 403
        assert get(server, "/ws", websocket_headers(server)).status == 403
        cookie = f"maglev-live-{server.port}"
        assert get(server, "/ws", websocket_headers(
            server, Cookie=f"{cookie}=wrong")).status == 403
        page = get(server, f"/?token={server.token}")
        assert page.status == 200
        set_cookie = page.getheader("Set-Cookie") or ""
        assert set_cookie.startswith(f"{cookie}={server.token};") and "HttpOnly" in set_cookie
        # the cookie lets the page's websocket past the token check (bokeh's own
        # handshake, which needs its session token, answers then)
        assert get(server, "/ws", websocket_headers(
            server, Cookie=f"{cookie}={server.token}")).status != 403
        static = get(server, "/static/js/bokeh.min.js")  # BokehJS itself: no token needed
        assert static.status == 200
    assert not server._thread.is_alive()


def page_of(server: live.LiveServer, driving: bool) -> live.LivePage:
    """A page of ``server`` built in this thread, as the server builds it for a browser;
    ``driving`` makes it the driver (the server's oldest connected page)."""
    from bokeh.document import Document

    page = live.LivePage(server, Document())
    server.driver = lambda: page.id if driving else "an older page"  # type: ignore[method-assign]
    return page


@pytest.mark.slow  # reads the FMUs' model descriptions; about 1 s
def test_the_page_sends_its_controls_to_the_manipulator_and_shows_a_refusal(session) -> None:
    server = live.LiveServer(session)  # not started: the page's callbacks only
    page = page_of(server, driving=True)
    assert page.fields["plant.payload_mass"].value == 20.0  # a suitcase by default
    page.fields["plant.payload_mass"].value = 500.0
    page._sender(("plant.payload_x", "plant.payload_y", "plant.payload_mass"))()
    assert "refused: plant.payload_mass: 500.0 is above its maximum 200 kg" in shown(page.message)
    page.fields["plant.payload_mass"].value = 20.0
    page.fields["controller.z_ref"].value = 0.5  # mm on the page, m for the model
    page._sender(("plant.payload_mass", "controller.z_ref"))()
    assert "plant.payload_mass = 20, controller.z_ref = 0.0005 from the next" in shown(page.message)
    assert [(v, value, source) for v, value, source in session.manipulator.pending] == [
        ("plant.payload_x", 0.0, "page"), ("plant.payload_y", 0.0, "page"),  # before 500 kg
        ("plant.payload_mass", 20.0, "page"), ("controller.z_ref", 0.0005, "page")]
    page.pace("factor", "0")
    assert "refused: factor: real-time factor must be a number > 0" in shown(page.message)
    page.pace("factor", "max")
    assert session.pacer.factor == float("inf")
    page.pace("reset")  # one session given, no factory: nothing to reset to
    assert "refused: reset: reset needs a session factory" in shown(page.message)
    watcher = page_of(server, driving=False)
    watcher.update()
    assert all(widget.disabled for widget in watcher.controls)
    watcher.request("plant.payload_mass", 10.0)
    assert "refused: this page watches: another page drives" in shown(watcher.message)
    assert len(session.manipulator.pending) == 4


@pytest.mark.slow  # reads the FMUs' model descriptions; about 1 s
def test_a_page_shows_the_run_as_the_session_began_it(session) -> None:
    """The switches and fields start at the scenario's values, not the model's starts."""
    from cosim.scenario import load_scenario

    scenario = load_scenario("suitcase")  # prop_on false, zero-power from 3 s, load at 0.5 s
    other = LiveSession(scenario, parameters={"controller.lev_on": "false"})
    assert other.initial_value("controller.prop_on") is False
    assert other.initial_value("controller.lev_on") is False
    assert other.initial_value("controller.zero_power") is False
    assert other.initial_value("plant.payload_x") == 0.3
    assert session.initial_value("controller.prop_on") is True


# --- a real browser ------------------------------------------------------------------

FIND = """
const find = (root, cls) => {
  for (const el of root.querySelectorAll('*')) {
    if (el.classList && el.classList.contains(cls)) return el;
    if (el.shadowRoot) { const found = find(el.shadowRoot, cls); if (found) return found; }
  }
  return null;
};
const host = find(document, arguments[0]);
return host && host.shadowRoot.querySelector(arguments[1]);
"""
MODEL = "return Bokeh.documents.length ? Bokeh.documents[0].get_model_by_name(arguments[0]) : null"


def chromium() -> Any:
    """A headless chromium under selenium (skips with the reason where there is none)."""
    webdriver = pytest.importorskip("selenium.webdriver", reason="needs selenium (test extra)")
    if not CHROMEDRIVER.exists():
        pytest.skip("needs Debian's chromium and chromium-driver (/usr/bin/chromedriver); "
                    ".ci/run installs them as root")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for argument in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                     "--window-size=1400,1250"):
        options.add_argument(argument)
    browser = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    browser.set_script_timeout(60)  # a loaded machine draws slowly
    return browser


def wait_for(what: Callable[[], Any], seconds: float = 40.0) -> Any:
    """``what()`` once it is truthy (polled every 50 ms), else AssertionError."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        value = what()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"not within {seconds} s: {what}")


class Visitor:
    """What the browser does on the page, in its own thread while the run goes on."""

    def __init__(self, browser: Any, stop: Callable[[], None]) -> None:
        self.browser, self.stop, self.seen = browser, stop, {}
        self.error: BaseException | None = None

    def model(self, name: str, attribute: str) -> Any:
        return self.browser.execute_script(
            f"const m = Bokeh.documents.length && Bokeh.documents[0].get_model_by_name("
            f"arguments[0]); return m ? m.{attribute} : null", name)

    def columns(self, *variables: str) -> np.ndarray:
        """The page's plotted columns of ``variables`` at one moment (time: s, gaps: mm)."""
        keys = ["time" if v == "time" else f"c{self.seen['names'].index(v)}" for v in variables]
        return np.array(self.browser.execute_script(
            "const d = window.Bokeh && Bokeh.documents[0]; const m = d && d.get_model_by_name("
            "'live-data'); return arguments[0].map(k => m ? Array.from(m.data[k]) : [])", keys),
            dtype=float)

    def click(self, name: str) -> None:
        self.browser.execute_script(FIND, f"maglev-{name}", "button").click()

    def type_into(self, variable: str, text: str) -> None:
        field = wait_for(lambda: self.browser.execute_script(FIND, variable.replace(
            ".", "-"), "input"))
        field.clear()
        field.send_keys(text + "\n")

    def sim_time(self) -> float:
        [times] = self.columns("time")
        return float(times[-1]) if len(times) else -1.0

    def visit(self, url: str) -> None:
        try:
            self._visit(url)
        except BaseException as error:  # told to the test's thread
            self.error = error
        finally:
            try:
                self.click("stop")
            except Exception:  # the page is gone: end the run without it
                self.stop()

    def _visit(self, url: str) -> None:
        b = self.browser
        self.seen["url"] = url
        b.get(url.split("?")[0])
        self.seen["refused"] = b.page_source
        b.get(url)
        wait_for(lambda: self.sim_time() > 1.0)
        # the page's update rate: the data source's streams counted in the page for 3 s
        b.execute_script("const m = Bokeh.documents[0].get_model_by_name('live-data'); "
                         "window.streams = 0; m.streaming.connect(() => window.streams++)")
        started, first = time.monotonic(), self.sim_time()
        time.sleep(3.0)
        streams, seconds = b.execute_script("return window.streams"), time.monotonic() - started
        self.seen["updates_per_s"] = streams / seconds
        self.seen["advanced"] = self.sim_time() - first
        self.seen["resources"] = b.execute_script(
            "return performance.getEntriesByType('resource').map(e => e.name)")
        self.type_into("plant.payload_mass", "500")
        self.click("place")
        wait_for(lambda: "above its maximum" in (self.model("message", "text") or ""))
        self.seen["refusal"] = self.model("message", "text")
        self.type_into("plant.payload_x", "0.3")
        self.type_into("plant.payload_y", "-0.4")
        self.type_into("plant.payload_mass", "20")
        self.seen["before_click"] = self.sim_time()
        self.click("place")
        wait_for(lambda: "payload_mass = 20" in (self.model("message", "text") or ""))
        self.seen["after_click"] = self.sim_time()
        wait_for(lambda: self.sim_time() > self.seen["after_click"] + 1.5)
        table = self.columns("time", *GAPS)
        self.seen["time"], self.seen["gaps"] = table[0], table[1:]
        if os.environ.get("MAGLEV_SCREENSHOT") == "1":
            b.save_screenshot(str(ROOT / "report" / "live_page.png"))
        self.seen["status"] = self.model("status", "text")


@pytest.mark.slow  # FMUs and a browser: about 15 s (up to 2 minutes on a loaded machine)
def test_a_browser_drives_a_live_session_and_the_result_holds_what_it_did(
        product_system, tmp_path) -> None:
    browser = chromium()
    sessions: list[LiveSession] = []

    def new_session() -> LiveSession:
        # (the page stops the run when it is done: the stop time is only a bound)
        sessions.append(LiveSession("live", factor=1.0, stop_time=240.0))
        return sessions[-1]
    visitor = Visitor(browser, lambda: sessions[-1].stop("the test's browser failed"))
    try:
        def announced(url: str) -> None:
            visitor.seen["names"] = sessions[0].names
            threading.Thread(target=visitor.visit, args=(url,), daemon=True).start()
        outcomes = live.serve(new_session, tmp_path, open_browser=False, announce=announced)
    finally:
        browser.quit()
    if visitor.error is not None:
        raise visitor.error
    seen = visitor.seen
    assert "403" in seen["refused"] and "token" in seen["refused"]
    origin = seen["url"].split("/?")[0]  # http://127.0.0.1:PORT: nothing from elsewhere
    assert seen["resources"] and all(url.startswith(origin + "/") for url in seen["resources"])
    # every REFRESH_MS (250 ms): 3.7-4 a second here, fewer when other work loads the machine;
    # a page that fell behind takes its backlog in bursts (6.3 a second seen on a loaded
    # machine), while one update per recorded row would be 100 a second
    assert 0.5 <= seen["updates_per_s"] <= 2e3 / live.REFRESH_MS
    assert seen["advanced"] > 0.5  # s of simulated time in those 3 s
    assert "refused: plant.payload_mass: 500.0 is above its maximum 200 kg" in seen["refusal"]
    # the gaps respond: the load at the rear corner (x 0.3 m, y -0.4 m) pulls them down
    # before the controller brings them back
    after = seen["time"] > seen["before_click"]  # (the page confirms a few rows late)
    before = seen["time"] < seen["before_click"]
    drop = seen["gaps"][:, before].mean(axis=1) - seen["gaps"][:, after].min(axis=1)
    assert drop.max() > 0.1  # mm (0.3 mm at the corner nearest the load)

    [outcome] = outcomes
    assert outcome.result.status == "stopped", outcome.result.message
    assert "stopped from the page" in outcome.result.message, outcome.result.message
    written = json.loads(outcome.paths["json"].read_text())
    placed = [m for m in written["manipulations"] if m["variable"] == "plant.payload_mass"]
    assert [(m["value"], m["source"]) for m in placed] == [(20.0, "page")]
    assert seen["before_click"] <= placed[0]["time"] <= seen["after_click"] + 0.3
    assert outcome.folder == tmp_path / "session-1" and outcome.paths["replay"].exists()
    assert written["pacing"]["factor"] == 1.0
    print(f"page updates per second: {seen['updates_per_s']:.2f}; pacing: {written['pacing']}")


@pytest.mark.slow  # reads the FMUs' model descriptions; about 1 s
@pytest.mark.parametrize("arguments, message", [
    (["--param", "plant.payload_mass=500"], "override plant.payload_mass: '500' is above its "
                                             "maximum 200 kg"),
    (["--param", "plant.body_mas=3"], "plant has no variable 'body_mas' (did you mean "
                                      "'plant.body_mass'"),
    (["--port", "70000"], "port must be 0 (any free one) .. 65535, got 70000"),
    (["--stop-time", "-1"], "--stop-time must be > 0, got -1.0"),
])
def test_maglev_live_refuses_bad_input_before_serving_a_page(
        product_system, tmp_path, capsys, arguments, message) -> None:
    from cosim import cli

    out = tmp_path / "out"
    assert cli.main(["live", "--no-browser", "--out", str(out), *arguments]) == cli.EXIT_BAD_INPUT
    captured = capsys.readouterr()
    assert message in captured.err and "live    http" not in captured.out
    assert not out.exists()


def started_live(tmp_path: Path) -> tuple[subprocess.Popen, str]:
    """`maglev live --no-browser` as a user starts it, and the URL it prints."""
    process = subprocess.Popen(
        [sys.executable, "-m", "cosim.cli", "live", "--no-browser", "--stop-time", "120",
         "--out", str(tmp_path / "out")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, cwd=ROOT)
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith("live "):
            return process, line.split()[-1]
    raise AssertionError(f"no URL printed: {process.communicate(timeout=30)}")


def simulated_time(browser: Any) -> float:
    text = browser.execute_script(
        "const m = window.Bokeh && Bokeh.documents.length && Bokeh.documents[0]"
        ".get_model_by_name('status'); return m ? m.text : ''") or ""
    found = re.search(r"t = ([0-9.]+) s", text)
    return float(found.group(1)) if found else 0.0


@pytest.mark.slow  # a whole `maglev live` process and a browser: about 15 s
@pytest.mark.parametrize("end", ["page closed", "ctrl-c"])
def test_maglev_live_ends_with_its_result_when_the_page_goes_or_on_ctrl_c(
        product_system, tmp_path, end) -> None:
    """Closing the only page ends the run after the grace time, written whole (exit 0);
    Ctrl-C with a page open ends it at once with the rows so far (exit 130)."""
    browser = chromium()
    process, url = started_live(tmp_path)
    try:
        browser.get(url)
        wait_for(lambda: simulated_time(browser) > 1.0)
        if end == "ctrl-c":
            process.send_signal(signal.SIGINT)
        else:
            browser.quit()
        out, err = process.communicate(timeout=120)
    finally:
        process.kill()
        with contextlib.suppress(Exception):
            browser.quit()
    folder = tmp_path / "out" / "session-1"
    written = json.loads((folder / ("live.json" if end == "page closed"
                                    else "live.partial.json")).read_text())
    if end == "page closed":
        assert process.returncode == 0, err
        assert written["status"] == "stopped" and "no page connected for 5 s" in written["message"]
        assert (folder / "replay.toml").is_file()
    else:
        assert process.returncode == 130, err
        assert written["status"] == "interrupted" and "Traceback" not in err
    assert written["reached_time"] > 1.0 and written["rows"] > 100
