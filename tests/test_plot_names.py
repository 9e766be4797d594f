"""Names from a user's system reach the plots (variable and component names, a controller's
label) and the file names: matplotlib's mathtext never parses them (``$...$`` failed the
whole figure, so a run saved no plots and no page), and a file name carries no raw
character of them."""

from __future__ import annotations

import numpy as np

from cosim.results.plots import plot_experiment, plot_signals
from cosim.results.recording import Recording
from cosim.results.styles import file_part, plain

HOSTILE = r"z$\undefinedcommand$"


def test_plain_escapes_mathtext_and_file_part_keeps_safe_names():
    assert plain(HOSTILE) == r"z\$\undefinedcommand\$"
    assert plain("plain name [m]") == "plain name [m]"
    assert file_part("load_2.b-c") == "load_2.b-c"
    for bad in ("a b", "../x", "\x1b[31mred", "a/b", "ü", ".."):
        got = file_part(bad)
        assert all(ch.isascii() and (ch.isalnum() or ch in "_-") for ch in got), got
    assert file_part("a b") != file_part("a_b") and file_part("a b") == file_part("a b")


def test_signal_plots_of_a_variable_named_with_mathtext(tmp_path):
    t = np.arange(200) * 1e-3
    names = ["time", f"load.{HOSTILE}", "load.y", f"{HOSTILE}.u"]
    rec = Recording(names, np.column_stack([t, np.sin(t), np.cos(t), t]))
    rec.meta["units"] = {"load.y": "$m$"}
    paths = plot_signals(rec, tmp_path, prefix="s")
    assert len(paths) == 2 and all(p.stat().st_size > 1000 for p in paths)
    assert paths[0].name == "s_signals_load.png"
    assert paths[1].name == f"s_signals_{file_part(HOSTILE)}.png"
    assert "$" not in paths[1].name and "\\" not in paths[1].name


def test_experiment_plots_of_a_controller_labelled_with_mathtext(tmp_path):
    t = np.arange(2000) * 1e-3
    cols = {
        "time": t,
        "trajectory.x_ref": 0.05 + 0 * t,
        "trajectory.v_ref": 0 * t,
        "plant.x": 0.05 + 1e-4 * np.sin(t),
        "plant.v": 1e-4 * np.cos(t),
        "plant.i_q": 0 * t,
        "plant.i_d": 0 * t,
        "plant.tau_m": 0 * t,
        "controller.tau_ref": 0 * t,
        "controller.u_q": 0 * t,
        "controller.u_d": 0 * t,
        **{f"controller.e_{j}": 1e-4 * np.sin(t) for j in (1, 2, 3, 4)},
    }
    rec = Recording(list(cols), np.column_stack(list(cols.values())))
    paths = plot_experiment({HOSTILE: rec}, tmp_path, prefix="p")
    assert paths and all(p.stat().st_size > 1000 for p in paths)
