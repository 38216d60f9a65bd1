"""A real browser: headless Chromium renders index.html and one report.html (issue 7 item 6).

Chromium is driven over the DevTools protocol (``websocket-client``): each page is loaded from
``file://``, every <img> must have decoded (``naturalWidth > 0``), no console error, JavaScript
exception or failed request may occur, no request may leave the file (self-contained), and a
full-page screenshot is kept in pytest's tmp folder (``.../artefacts/*.png``). Where Chromium is
missing the test is skipped with that reason (the README's Quickstart on a fresh machine), except in
CI (``CI=true``), where ``.ci/run`` installs Debian's ``chromium`` and a missing browser fails
(`conftest.require_tool`).
"""

from __future__ import annotations

import base64
import json
import os
import re
import subprocess
import time
from pathlib import Path

import pytest
from conftest import absent_tool, in_ci, require_tool
from test_report import make_dataset, run_cli

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


CHROMIUM_INSTALL = f"looked for {', '.join(CHROMIUM_NAMES)} or $CHROMIUM; install Debian's 'chromium' package"


def chromium_binary() -> str:
    """The headless browser; absent, the test is skipped with the reason, or failed in CI."""
    return require_tool((os.environ.get("CHROMIUM", ""), *CHROMIUM_NAMES), "headless Chromium", CHROMIUM_INSTALL)


@pytest.mark.parametrize(("environ", "outcome"), [
    ({}, "skip"), ({"CI": "true"}, "fail"), ({"CI": "TRUE"}, "fail"), ({"CI": "1"}, "fail"),
    ({"CI": "false"}, "skip"), ({"CI": ""}, "skip"), ({"CI": "0"}, "skip")])
def test_a_missing_browser_skips_on_a_fresh_machine_and_fails_in_ci(environ, outcome):
    assert in_ci(environ) is (outcome == "fail")
    kind, reason = absent_tool("headless Chromium", CHROMIUM_INSTALL, environ)
    assert kind == outcome
    assert reason.startswith("headless Chromium is not installed (looked for chromium, chromium-browser")
    assert ("CI=true: .ci/run installs it" in reason) is (outcome == "fail")


def test_chromium_binary_skips_or_fails_by_ci_where_no_browser_is_on_the_path(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))  # an empty folder: no browser anywhere
    monkeypatch.delenv("CHROMIUM", raising=False)
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="headless Chromium is not installed"):
        chromium_binary()
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI=true: .ci/run installs it"):
        chromium_binary()
    fake = tmp_path / "chromium"  # and one on the path is found, in CI or not
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    assert chromium_binary() == str(fake)


class DevTools:
    """A minimal DevTools-protocol session with one page target."""

    def __init__(self, binary: str, profile: Path):
        import websocket  # here, not at the top: the collection does not pay for it

        self.proc = subprocess.Popen(
            [binary, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             "--no-first-run", "--no-default-browser-check", "--remote-debugging-port=0",
             f"--user-data-dir={profile}", "--window-size=1280,900", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        url = None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and url is None:
            line = self.proc.stderr.readline()
            if not line and self.proc.poll() is not None:
                break
            m = re.search(r"DevTools listening on (ws://\S+)", line)
            url = m.group(1) if m else None
        if url is None:
            self.proc.kill()
            pytest.fail(f"Chromium did not start its DevTools endpoint (exit code {self.proc.poll()})")
        port = re.search(r":(\d+)/", url).group(1)
        import urllib.request

        targets = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10).read())
        page = next(t for t in targets if t["type"] == "page")
        self.ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=60, suppress_origin=True)
        self.next_id, self.events = 0, []
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.call(f"{domain}.enable")

    def call(self, method: str, **params):
        self.next_id += 1
        my_id = self.next_id
        self.ws.send(json.dumps({"id": my_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == my_id:
                if "error" in msg:
                    raise AssertionError(f"DevTools {method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_event(self, method: str, timeout: float = 60.0) -> dict:
        deadline = time.monotonic() + timeout
        for i, e in enumerate(self.events):
            if e.get("method") == method:
                return self.events.pop(i)
        while time.monotonic() < deadline:
            msg = json.loads(self.ws.recv())
            if msg.get("method") == method:
                return msg
            self.events.append(msg)
        raise AssertionError(f"no {method} within {timeout} s")

    def close(self) -> None:
        try:
            self.ws.close()
        finally:
            self.proc.kill()
            self.proc.wait(timeout=30)

    def load(self, url: str) -> list[str]:
        """Navigate to ``url``, wait for the load event; return the problems seen (errors, failed requests)."""
        self.events.clear()
        self.call("Page.navigate", url=url)
        self.wait_event("Page.loadEventFired")
        self.call("Runtime.evaluate", expression="new Promise(r => setTimeout(r, 200))", awaitPromise=True)
        problems = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                problems.append(f"console.{p['type']}: {p.get('args')}")
            elif m == "Runtime.exceptionThrown":
                problems.append(f"exception: {p['exceptionDetails'].get('text')}")
            elif m == "Log.entryAdded" and p["entry"].get("level") == "error":
                problems.append(f"log error: {p['entry'].get('text')} {p['entry'].get('url', '')}")
            elif m == "Network.loadingFailed":
                problems.append(f"request failed: {p.get('errorText')} ({p.get('type')})")
            elif m == "Network.requestWillBeSent" and not p["request"]["url"].startswith(("file:", "data:")):
                problems.append(f"external request: {p['request']['url']}")
        return problems

    def evaluate(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in r:
            raise AssertionError(f"evaluate {expression!r}: {r['exceptionDetails']}")
        return r["result"]["value"]

    def screenshot(self, path: Path) -> bytes:
        png = base64.b64decode(self.call("Page.captureScreenshot", format="png", captureBeyondViewport=True)["data"])
        path.write_bytes(png)
        return png


IMAGES = """Array.from(document.images).map(i => ({src: i.src.slice(0, 40), ok: i.complete && i.naturalWidth > 0,
w: i.naturalWidth}))"""


#: The width every page must fit without horizontal scrolling (issue 15).
WIDTH = 1280
OVERFLOW = """(function () {
  var w = document.documentElement.clientWidth, bad = [];
  document.querySelectorAll('body *').forEach(function (e) {
    var r = e.getBoundingClientRect();
    if (r.right > w + 1 && getComputedStyle(e).position !== 'fixed') bad.push(e.tagName + ' ' + Math.round(r.right));
  });
  return {scroll: document.documentElement.scrollWidth, width: w, bad: bad.slice(0, 5)};
})()"""
FIRST = """(function () {
  var h1 = document.querySelector('h1'), s = document.getElementById('summary');
  return {summary: !!s, next: h1 ? (h1.nextElementSibling || {}).id : null,
          text: s ? s.innerText : '', beforeData: s && Array.from(document.querySelectorAll('h2')).findIndex(
            function (h) { return s.contains(h); }) === 0};
})()"""


def artefact_folder(tmp_path: Path) -> Path:
    """Screenshots go to $TAPEID_ARTEFACTS (CI keeps that folder) or pytest's tmp folder."""
    folder = Path(os.environ.get("TAPEID_ARTEFACTS") or tmp_path / "artefacts")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def test_reports_render_in_headless_chromium(tmp_path):
    binary = chromium_binary()
    make_dataset(tmp_path / "drive-a", seed=11)
    (tmp_path / "not-a-dataset").mkdir()
    # a failure whose message is long: it must wrap, not widen the index past 1,280 px
    long_name = tmp_path / ("a-dataset-folder-with-a-very-long-name-" * 3).rstrip("-")
    long_name.mkdir()
    (long_name / "dataset.toml").write_text("not = [valid toml\n")
    out = tmp_path / "out"
    assert run_cli(["report", str(tmp_path / "drive-a"), str(tmp_path / "not-a-dataset"), str(long_name),
                    "-o", str(out), "--format", "html,json", "--quiet", "--fmax", "60"]) == 2
    artefacts = artefact_folder(tmp_path)
    tools = DevTools(binary, tmp_path / "profile")
    try:
        tools.call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=900, deviceScaleFactor=1, mobile=False)
        for page, shot, n_images, text in (
                (out / "index.html", "index.png", 0, "drive-a"),
                (out / "drive-a" / "report.html", "report-drive-a.png", 6, "Fitted parameters"),
                (out / "not-a-dataset" / "report.html", "report-failed.png", 0, "not a dataset")):
            problems = tools.load(page.as_uri())
            assert problems == [], f"{page.name}: {problems}"
            images = tools.evaluate(IMAGES)
            assert len(images) >= n_images and all(i["ok"] for i in images), images
            assert text in tools.evaluate("document.body.innerText")
            assert tools.evaluate("document.title").startswith("tapeid")
            o = tools.evaluate(OVERFLOW)
            assert o["scroll"] <= WIDTH and not o["bad"], f"{page}: wider than {WIDTH} px: {o}"
            if page.name == "report.html":
                first = tools.evaluate(FIRST)
                assert first["summary"] and first["next"] == "summary" and first["beforeData"], first
                assert "Next step" in first["text"] or "next step" in first["text"], first
            png = tools.screenshot(artefacts / shot)
            assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
        # the index links to the report, and the link resolves to a page that loads
        tools.load((out / "index.html").as_uri())
        href = tools.evaluate("document.querySelector('a[href$=\"report.html\"]').href")
        assert href == (out / "drive-a" / "report.html").as_uri()
        # a broken image would be seen: the check is not vacuous
        broken = tmp_path / "broken.html"
        broken.write_text('<!DOCTYPE html><html><head><title>x</title></head><body>'
                          '<img src="data:image/png;base64,AAAA"></body></html>')
        tools.load(broken.as_uri())
        assert [i["ok"] for i in tools.evaluate(IMAGES)] == [False]
        tools.load((out / "drive-a" / "report.html").as_uri())
        tools.call("Emulation.setEmulatedMedia", media="print")  # the printable layout renders too
        tools.screenshot(artefacts / "report-drive-a-print.png")
    finally:
        tools.close()
    assert {"index.png", "report-drive-a-print.png", "report-drive-a.png", "report-failed.png"} <= {
        p.name for p in artefacts.iterdir()}
