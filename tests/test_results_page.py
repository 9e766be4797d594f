"""The plots' layout (zoom windows, limits that do not squash the signal, --window) and the
results page (results/index.html) that ``emla-cosim run`` writes, loaded in a real
headless Chromium (Debian's ``chromium`` and ``chromium-driver``, .ci/run installs them)
through chromedriver's WebDriver HTTP interface: the page loads, shows the table and
every image, and logs no console error."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from cosim.results.plots import plot_experiment, zoom_windows
from cosim.results.recording import Recording

REPO = Path(__file__).resolve().parents[1]


def _skip_or_fail(reason: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


def _rec(duration=200.0, h=1e-3, seed=0):
    """A synthetic closed-loop recording: a stroke from 5 s to 17 s, the load step at
    165 s, 1 kHz noise on the currents."""
    t = np.arange(round(duration / h)) * h
    rng = np.random.default_rng(seed)
    s = np.clip((t - 5.0) / 12.0, 0.0, 1.0)
    x_ref = 0.05 + 0.2 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    v_ref = np.gradient(x_ref, h)
    v_ref[(t < 5.0) | (t > 17.0)] = 0.0
    F_L = np.interp(t, [0, 165, 166, duration], [0, 0, 25000, 25000])
    cols = {
        "time": t,
        "trajectory.x_ref": x_ref,
        "trajectory.v_ref": v_ref,
        "plant.x": x_ref + 1e-4,
        "plant.v": v_ref,
        "plant.F_L": F_L,
        "plant.i_q": 2.0 + F_L / 5000 + rng.normal(0, 0.3, t.size),
        "plant.i_d": rng.normal(0, 0.3, t.size),
        "plant.tau_m": 1.0 + F_L / 4000,
        "controller.tau_ref": 1.0 + F_L / 4000,
        "controller.u_q": 20.0 + 0 * t,
        "controller.u_d": 0 * t,
    }
    for j, sc in enumerate((1e-3, 1e-2, 1.0, 0.5), start=1):
        cols[f"controller.e_{j}"] = sc * rng.normal(0, 0.1, t.size)
    return Recording(list(cols), np.column_stack(list(cols.values())))


def test_zoom_windows_follow_the_start_the_load_step_and_the_first_stroke():
    w = zoom_windows(_rec())
    assert w == {"start": (0.0, 5.0), "load step": (160.0, 170.0), "stroke": (4.5, 17.5)}
    short = zoom_windows(_rec(duration=20.0))  # the load step is not in a 20 s run
    assert "load step" not in short and short["start"] == (0.0, 5.0)


def test_limits_far_off_the_data_are_named_not_drawn(tmp_path):
    """The +-86.6 A current limit against currents of a few amperes: no line (which would
    squash i_q into a flat band), the limit named in the panel instead."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cosim.results.plots import _limits

    fig, ax = plt.subplots()
    ax.plot([0, 1, 2], [1.0, 5.0, 3.0])
    _limits(ax, (86.6, -86.6), "A", "current")
    lo, hi = ax.get_ylim()
    assert hi < 10 and lo > -5  # the signal keeps the axis
    assert any("current +-86.6 A: off scale" in t.get_text() for t in ax.texts)
    ax2 = plt.subplots()[1]
    ax2.plot([0, 1], [50.0, 58.0])
    _limits(ax2, (60.0, -60.0), "A", "rho_3")  # +60 near the data: drawn; -60 named
    assert ax2.get_ylim()[1] >= 60.0
    assert any("rho_3 -60 A: off scale" in t.get_text() for t in ax2.texts)
    plt.close("all")


def test_plot_window_and_bad_windows(tmp_path):
    recs = {"PID": _rec(duration=30.0)}
    paths = plot_experiment(recs, tmp_path, prefix="w", window=(3.0, 8.0))
    assert {p.name for p in paths} >= {"w_tracking.png", "w_errors.png", "w_load.png"}
    with pytest.raises(ValueError, match=r"window 40:50 s is outside the run"):
        plot_experiment(recs, tmp_path, prefix="w", window=(40.0, 50.0))
    with pytest.raises(ValueError, match=r"expected T0 < T1"):
        plot_experiment(recs, tmp_path, prefix="w", window=(8.0, 3.0))


def test_cli_plot_window(tmp_path):
    _rec(duration=12.0).save(tmp_path / "r", ("npz",))
    cmd = [
        sys.executable,
        "-m",
        "cosim.cli",
        "plot",
        str(tmp_path / "r.npz"),
        "--out",
        str(tmp_path / "p"),
    ]
    r = subprocess.run(cmd + ["--window", "4:6"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "p" / "replot_tracking.png").is_file()
    r = subprocess.run(cmd + ["--window", "6"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and "'6': expected T0:T1 in seconds" in r.stderr
    r = subprocess.run(cmd + ["--window", "6:4"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and "'6:4': expected T0:T1 with T0 < T1" in r.stderr


# --- the results page ---------------------------------------------------------------


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.images, self.tables, self.scripts = [], [], 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a["src"])
        elif tag == "table":
            self.tables.append(a.get("id") or a.get("class"))
        elif tag == "script":
            self.scripts += 1


@pytest.fixture(scope="module")
def results(fmu_dir, tmp_path_factory):
    """``emla-cosim run scenarios/short.toml`` (both controllers) into a fresh folder."""
    out = tmp_path_factory.mktemp("results")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cosim.cli",
            "run",
            str(REPO / "scenarios" / "short.toml"),
            "--fmu-dir",
            str(fmu_dir),
            "--out",
            str(out),
            "-q",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=1200,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"results page {out / 'index.html'}" in r.stdout
    return out


@pytest.mark.slow
def test_run_writes_a_static_results_page(results):
    page = (results / "index.html").read_text()
    p = _Page()
    p.feed(page)
    pngs = sorted(q.name for q in results.glob("*.png"))
    assert pngs and sorted(p.images) == pngs  # every plot, by its relative name
    assert p.tables[:1] == ["table-ii"] and "versions" in p.tables
    assert p.tables.count("criteria") == 2 and p.scripts == 0
    for text in (
        "paper DRS-BLF",
        "ours PID",
        "Position error, loaded (m)",
        "emla-cosim run",
        "short_drs-blf.npz",
        "pythonfmu",
        "passed",
    ):
        assert text in page, text
    assert "http://" not in page and "https://" not in page  # nothing external


class _Driver:
    """chromedriver (Debian) through its W3C WebDriver HTTP interface."""

    def __init__(self, tmp_path):
        chromium = shutil.which("chromium")
        driver = shutil.which("chromedriver")
        if not chromium or not driver:
            _skip_or_fail(
                "headless browser unavailable: install Debian's chromium and chromium-driver"
            )
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.proc = subprocess.Popen(
            [driver, f"--port={self.port}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        deadline = time.monotonic() + 30
        while True:
            try:
                self._call("GET", "/status")
                break
            except OSError:
                if time.monotonic() > deadline:
                    self.proc.kill()
                    raise
                time.sleep(0.2)
        args = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}",
        ]
        caps = {
            "capabilities": {
                "alwaysMatch": {
                    "browserName": "chrome",
                    "goog:chromeOptions": {"binary": chromium, "args": args},
                    "goog:loggingPrefs": {"browser": "ALL"},
                }
            }
        }
        self.session = self._call("POST", "/session", caps)["value"]["sessionId"]

    def _call(self, method, path, body=None):
        req = urllib.request.Request(
            f"http://127.0.0.1:{self.port}{path}",
            method=method,
            data=None if body is None else json.dumps(body).encode(),
            headers={"Content-Type": "application/json"},
        )
        with urllib.request.urlopen(req, timeout=120) as r:
            return json.loads(r.read())

    def call(self, method, path, body=None):
        return self._call(method, f"/session/{self.session}{path}", body)["value"]

    def close(self):
        try:
            self._call("DELETE", f"/session/{self.session}")
        finally:
            self.proc.terminate()
            self.proc.wait(timeout=30)


@pytest.mark.slow
def test_results_page_in_headless_chromium(results, tmp_path):
    drv = _Driver(tmp_path)
    try:
        drv.call("POST", "/url", {"url": (results / "index.html").as_uri()})
        state = drv.call(
            "POST",
            "/execute/sync",
            {
                "script": """
            const imgs = Array.from(document.images);
            const t = document.getElementById('table-ii');
            const g = document.getElementById('gains');
            return {ready: document.readyState, title: document.title,
                    rows: t ? t.rows.length : 0,
                    gains: g ? Array.from(g.rows).map(r => r.innerText) : [],
                    captions: Array.from(document.querySelectorAll('figcaption'))
                                   .map(c => c.innerText),
                    tableShown: t ? t.getBoundingClientRect().height > 0 : false,
                    images: imgs.map(i => [i.getAttribute('src'), i.complete,
                                           i.naturalWidth, i.getBoundingClientRect().width])};
        """,
                "args": [],
            },
        )
        logs = drv.call("POST", "/se/log", {"type": "browser"})
    finally:
        drv.close()
    assert state["ready"] == "complete" and state["title"] == "emla-cosim: scenario short"
    assert state["tableShown"] and state["rows"] > 10
    pngs = sorted(q.name for q in results.glob("*.png"))
    assert sorted(src for src, *_ in state["images"]) == pngs
    for src, complete, natural, shown in state["images"]:
        assert complete and natural > 100 and shown > 100, (src, complete, natural, shown)
    errors = [e for e in logs if e.get("level") == "SEVERE"]
    assert not errors, errors
    # a caption under every figure saying what it shows, and the gains behind the numbers
    assert len(state["captions"]) == len(pngs)
    assert all(": " in c and len(c) > 60 for c in state["captions"]), state["captions"]
    assert len(state["gains"]) == 3  # the header, the DRS-BLF's file, the PID's file
    assert "drs-blf_gains.json" in state["gains"][1] and "pid_gains.json" in state["gains"][2]


@pytest.mark.slow
def test_browser_test_sees_a_broken_image(results, tmp_path):
    """The browser check can fail: a page with a missing image logs a console error and
    the image has no size."""
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "index.html").write_text((results / "index.html").read_text())
    drv = _Driver(tmp_path)
    try:
        drv.call("POST", "/url", {"url": (bad / "index.html").as_uri()})
        natural = drv.call(
            "POST",
            "/execute/sync",
            {"script": "return Array.from(document.images).map(i => i.naturalWidth);", "args": []},
        )
        logs = drv.call("POST", "/se/log", {"type": "browser"})
    finally:
        drv.close()
    assert natural and all(n == 0 for n in natural)
    assert any(e.get("level") == "SEVERE" for e in logs), logs
