"""The live page in a real browser: Debian's Chromium driven by Playwright, against a real
run (worker process, shared memory, real clock) serving it."""

from __future__ import annotations

import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from contracts import shm_names

playwright = pytest.importorskip("playwright.sync_api", reason="the test extra installs it")

CHROMIUM = (
    os.environ.get("CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
)


def _browser(p):
    # Fails, not skips, when the browser cannot start: CI installs it (.ci/run).
    assert CHROMIUM, "no Chromium: apt-get install chromium (scripts/test does where it can)"
    return p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"], headless=True)


def _serve(tmp_path: Path, *args: str) -> tuple[subprocess.Popen[str], str, Path]:
    telemetry = tmp_path / "telemetry.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "anytime_mcts.app.cli", "run", "--plant", "Pendulum-v1",
         "--telemetry", str(telemetry), *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stdout is not None
    url = proc.stdout.readline().strip()
    assert url.startswith("http://127.0.0.1:"), (url, proc.stderr.read() if proc.poll() else "")
    return proc, url, telemetry


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.mark.slow
def test_the_page_follows_the_run_and_its_push_is_cut_and_re_decided(tmp_path):
    proc, url, telemetry = _serve(tmp_path, "--view", "web", "--episodes", "3")
    try:
        with playwright.sync_playwright() as p:
            browser = _browser(p)
            page = browser.new_page()
            page.goto(url)
            page.wait_for_function("window.view && view.rows.length > 5", timeout=30_000)
            first = int(page.inner_text("#step"))
            page.wait_for_function(f"+document.getElementById('step').textContent > {first + 5}")
            # A point per decision, with how long before its deadline it was published.
            decisions = page.evaluate("view.decisions")
            assert decisions and all(isinstance(d["before_ms"], int | float) for d in decisions)
            # The mass slider: the plant's m is set; the worker's fit of it is adopted and
            # shown, nearer the plant's value than the model's 1.0. Within 200 base steps:
            # the 40 holds in 4 runs of 5 here (8, 9, 28, 28; once 148), the fit
            # weighing the transitions from before the change (docs/web.md).
            page.evaluate(
                "(() => { const s = document.getElementById('set-m'); s.value = 1.5;"
                " s.dispatchEvent(new Event('change')); })()"
            )
            page.wait_for_function("view.events.some(e => e.event === 'set')", timeout=5_000)
            at = page.evaluate("view.events.find(e => e.event === 'set')")
            assert (at["name"], at["value"]) == ("m", 1.5)
            page.wait_for_function("view.learned.m !== undefined", timeout=30_000)
            learned = page.evaluate("view.learned.m")
            assert learned["step"] - at["step"] <= 200, (at, learned)
            assert abs(learned["value"] - 1.5) < 0.5, learned
            assert "plant 1.5" in page.inner_text("#learned")
            # Push: the plant's state moves; the runtime cuts the edge and decides again. The
            # page's lines are the telemetry's (the file gets them too: checked at the end).
            page.click("#push")
            page.wait_for_function("view.events.some(e => e.event === 'push')", timeout=5_000)
            k = page.evaluate("view.events.find(e => e.event === 'push').step")
            page.wait_for_function(f"view.rows.at(-1).step > {k + 3}")
            rows = {r["step"]: r for r in page.evaluate("view.rows")}
            ticks = sorted(
                d["step"] for d in page.evaluate("view.decisions") if d["kind"] != "miss"
            )
            before = rows[k]
            # A decision at tick t starts step t + 1; step k + 1 is the first from the
            # pushed state, and its observation reaches the worker a period before tick
            # k + 1. The edge in force on step k + 1 is cut at tick k + 1 if it runs on past
            # it; else it ends there, and tick k + 1's decision is searched from the
            # pushed state. Either way a decision from the pushed state at tick k + 1.
            start = max(t for t in ticks if t <= k)
            cut = rows[k + 2]["preemptions"] > before["preemptions"]
            runs_on = start + rows[k + 1]["tau"] > k + 1
            assert cut == runs_on, (start, rows[k + 1]["tau"], cut)
            assert k + 1 in ticks
            assert rows[k + 2]["corrections"] > before["corrections"]
            # A reload and a second tab: the same run, going on.
            at = int(page.inner_text("#step"))
            page.reload()
            page.wait_for_function(f"view.rows.length > 0 && view.rows.at(-1).step > {at}")
            other = browser.new_page()
            other.goto(url)
            other.wait_for_function("view.rows.length > 0")
            mine, theirs = page.evaluate("view.rows[0]"), other.evaluate("view.rows[0]")
            assert mine == theirs
            # The page's own latency: a decision's line to its point, within a base step.
            page.wait_for_function("view.latency.length >= 100", timeout=60_000)
            latency = sorted(page.evaluate("view.latency") + other.evaluate("view.latency"))
            p95, p99 = (latency[int(q * (len(latency) - 1))] for q in (0.95, 0.99))
            median = statistics.median(latency)
            print(
                f"page latency: p50 {median:.1f} p95 {p95:.1f} p99 {p99:.1f} ms, n {len(latency)}"
            )
            period_ms = 50.0
            assert len(latency) >= 100 and p95 <= period_ms, (
                f"p95 {p95:.1f} ms of {len(latency)}; median {median:.1f}, p99 {p99:.1f}"
            )
            other.close()
            page.close()
            browser.close()
    finally:
        proc.terminate()
        proc.communicate(timeout=30)  # and closes its pipes
    time.sleep(0.5)
    assert not shm_names()
    # What the page showed is in the file: the push, replayable from it.
    lines = _lines(telemetry)
    assert [e["step"] for e in lines if e.get("event") == "push"] == [k]
    file_rows = {
        r["step"]: r for r in lines if "lateness_ms" in r and r["episode"] == before["episode"]
    }
    assert file_rows[k] == before


@pytest.mark.slow
def test_view_replays_a_telemetry_file_and_scrubs_through_it(tmp_path):
    telemetry = tmp_path / "run.jsonl"
    subprocess.run(
        [sys.executable, "-m", "anytime_mcts.app.cli", "run", "--plant", "Pendulum-v1",
         "--clock", "sim", "--sims-per-step", "20", "--max-steps", "30",
         "--telemetry", str(telemetry)],
        check=True, capture_output=True,
    )  # fmt: skip
    steps = [r["step"] for r in _lines(telemetry) if "lateness_ms" in r]
    assert steps == list(range(1, 31))
    proc = subprocess.Popen(
        [sys.executable, "-m", "anytime_mcts.app.cli", "view", str(telemetry)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().strip()
        with playwright.sync_playwright() as p:
            browser = _browser(p)
            page = browser.new_page()
            page.goto(url)
            page.wait_for_function("view.rows.length === 30")
            assert page.inner_text("#title") == "anytime-mcts: Pendulum-v1"  # the run line
            assert page.evaluate("view.shown") == 30  # the newest row, until scrubbed
            page.evaluate(
                "(() => { const s = document.getElementById('scrub'); s.value = 5;"
                " s.dispatchEvent(new Event('input')); })()"
            )
            assert page.evaluate("view.shown") == 6
            browser.close()
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err


def test_a_page_served_beyond_this_machine_needs_its_token():
    from anytime_mcts.app.web import WebView

    with WebView({"plant": "Pendulum-v1"}, host="0.0.0.0") as page:
        assert page.token and page.url.endswith(f"?token={page.token}")
        bare = page.url.split("?")[0].replace("0.0.0.0", "127.0.0.1")
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(bare, timeout=10)
        assert refused.value.code == 403
        refused.value.close()
        with urllib.request.urlopen(f"{bare}?token={page.token}", timeout=10) as ok:
            assert b"anytime-mcts" in ok.read()
    with WebView({"plant": "Pendulum-v1"}) as page:  # 127.0.0.1: no token
        assert page.token is None and page.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(page.url, timeout=10) as ok:
            assert ok.status == 200


def test_bad_page_options_are_one_line():
    from anytime_mcts import ConfigError
    from anytime_mcts.app.web import WebView

    for port in (-1, 65536, 1.5, True):
        with pytest.raises(ConfigError, match=r"^port is .*; allowed: an integer from 0"):
            WebView({}, port=port)
    taken = WebView({})
    try:
        with pytest.raises(ConfigError, match=rf"^port {taken.port} on 127.0.0.1: .*; allowed"):
            WebView({}, port=taken.port)
    finally:
        taken.close()
    with pytest.raises(ConfigError, match=r"^host is 'no.such.host.invalid'; allowed"):
        WebView({}, host="no.such.host.invalid")
    out = subprocess.run(
        [sys.executable, "-m", "anytime_mcts.app.cli", "view", "/no/such/file.jsonl"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode != 0 and out.stderr.strip().splitlines()[-1].endswith(
        "view '/no/such/file.jsonl': No such file or directory"
    )


@pytest.mark.slow
def test_the_demo_serves_its_page_and_prints_the_url_first(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "anytime_mcts.app.cli", "demo", "--web", "--out", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:"), url
        with urllib.request.urlopen(url, timeout=10) as page:
            assert b"static/view.js" in page.read()
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "return" in out and (tmp_path / "telemetry.jsonl").exists()
    lines = _lines(tmp_path / "telemetry.jsonl")
    assert lines[0] == {"event": "run", "plant": "Pendulum-v1", "period": 0.05}


@pytest.mark.filterwarnings("ignore::plants.SlowModelWarning")
def test_the_controls_are_the_ones_each_plant_takes_and_each_is_an_event():
    import io

    import numpy as np

    import plants
    from anytime_mcts.app.page import page_controls, push_of, sliders_of
    from anytime_mcts.runtime import StepRow, Telemetry

    pendulum = plants.make("Pendulum-v1")
    assert push_of(pendulum).tolist() == [0.0, 4.0]  # the demo's push
    assert set(sliders_of(pendulum)) == {"m", "g"}
    cartpole = plants.make("CartPole-v1")
    assert push_of(cartpole).tolist() == [0.0, 0.0, 0.0, 1.0] and sliders_of(cartpole) == {}
    pole = plants.make("InvertedPendulum-v5")  # MuJoCo: no state vector to push; its mass
    assert push_of(pole) is None and list(sliders_of(pole)) == ["body_mass:pole"]

    class Page:  # the commands a page sent; the page itself is the browser tests' subject
        def __init__(self):
            self.info = {"parameters": sliders_of(pole)}
            self.sent = [
                {"control": "set", "name": "body_mass:pole", "value": 9.0},
                {"control": "set", "name": "body_mass:pole", "value": 1e6},  # off the slider
                {"control": "set", "name": "body_mass:cart", "value": 9.0},  # no slider
                {"control": "push"},  # nothing to push
            ]

        def commands(self):
            out, self.sent = self.sent, []
            return out

    buf = io.StringIO()
    pole.reset(0)
    apply = page_controls(Page(), pole, Telemetry(buf))
    apply(StepRow(1, 0.04, 3, 0.0, 1, 10, 0.0, 1.0, 0, 0, 0), None)
    model = pole.env.unwrapped.model
    assert np.isclose(model.body_mass[model.body("pole").id], 9.0)
    events = [json.loads(line) for line in buf.getvalue().splitlines()]
    assert [(e["event"], e["step"], e["name"], e["value"]) for e in events] == [
        ("set", 3, "body_mass:pole", 9.0)
    ]
    for plant in (pendulum, cartpole, pole):
        plant.close()
