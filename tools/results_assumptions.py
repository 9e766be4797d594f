"""The sections of docs/results.md on what decides the answer (``tools/results_md.py``
calls ``sections``): this version's runs with both event counts and the true rows, the
delay margin, which assumption moves each row, the gain caps relaxed, the rig's chain; and
beside each interface's tuning, every committed loop gain against its stability limit; what
the zero-delay idealisation hid."""

from __future__ import annotations

import json
import math
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RES = REPO / "docs" / "results"
LABEL = {"drs-blf": "DRS-BLF", "pid": "PID", "drs-blf-i": "DRS-BLF-I"}
INTERFACES = ("torque", "voltage")

RUN_ROWS = (
    ("position_error_unloaded", "position RMS, unloaded (mm)", 1e3),
    ("position_error_true_unloaded", "... of the true rod (mm)", 1e3),
    ("position_error_loaded", "position RMS, loaded (mm)", 1e3),
    ("position_error_true_loaded", "... of the true rod (mm)", 1e3),
    ("velocity_error_unloaded", "velocity RMS, unloaded (mm/s)", 1e3),
    ("velocity_error_true_unloaded", "... of the true rod (mm/s)", 1e3),
    ("velocity_error_loaded", "velocity RMS, loaded (mm/s)", 1e3),
    ("velocity_error_true_loaded", "... of the true rod (mm/s)", 1e3),
    ("torque_effort_loaded", "air-gap torque RMS, loaded (N m)", 1.0),
    ("convergence_time", "settling into 0.1 mm (s)", 1.0),
    ("constraint_events", "constraint events (the law's own e_j)", 1.0),
    ("tracking_events", "tracking-bound events (v - v_ref)", 1.0),
    ("peak_law_e2_over_rho2", "peak \\|e2\\| (the law's own) / rho_2", 1.0),
    ("peak_e2_over_rho2", "peak \\|v - v_ref\\| / rho_2", 1.0),
)


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _fmt(v, scale: float = 1.0) -> str:
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else "nan"
    x = v * scale
    return f"{x:.4g}" if isinstance(v, float) else str(v)


def _metrics_table(doc: dict, rows=RUN_ROWS) -> list[str]:
    cs = [c for c in LABEL if c in doc]
    out = ["| figure | " + " | ".join(LABEL[c] for c in cs) + " |", "|---|" + "---|" * len(cs)]
    for key, label, scale in rows:
        out.append(
            f"| {label} | " + " | ".join(_fmt(doc[c]["metrics"].get(key), scale) for c in cs) + " |"
        )
    return out


def runs() -> list[str]:
    out = [
        "## This version's runs: both event counts, measured and true rows",
        "",
        "`emla-cosim run scenarios/paper.toml --interface INTERFACE --out results/run_INTERFACE`, "
        "then `cp results/run_INTERFACE/paper_metrics.json docs/results/run/INTERFACE/`: the "
        "committed gains of `cosim/params/` at this version (each the seed its interface's "
        "study committed, above). The measured rows are what the controller "
        "reads (the 18-bit position, the encoder velocity), the true rows the rod's; "
        "`constraint events` counts the errors each law bounds itself (the DRS-BLF's e_2 = "
        "v - v_ref - u1), `tracking-bound events` v - v_ref (docs/metrics.md).",
        "",
    ]
    for itf in INTERFACES:
        doc = _load(RES / "run" / itf / "paper_metrics.json")
        if doc is None:
            continue
        out += [f"**{itf} interface**", "", *_metrics_table(doc), ""]
    return out


def _sens(itf: str) -> dict | None:
    return _load(RES / "sensitivity" / itf / "sensitivity.json")


def _stale(itf: str, doc: dict) -> list[str]:
    """One sentence when a controller's nominal point of the sensitivity study is not this
    version's run of it (the study ran with gains committed before), else nothing."""
    run = _load(RES / "run" / itf / "paper_metrics.json") or {}
    keys = ("position_error_unloaded", "position_error_loaded", "torque_effort_loaded")
    old = [
        LABEL[c]
        for c, res in doc["results"].items()
        if c in run
        and any(res.get("", {}).get("nominal", {}).get(k) != run[c]["metrics"].get(k) for k in keys)
    ]
    if not old:
        return []
    return [
        f"Run with the {', '.join(old)} gains committed before this version's: "
        f"{'their' if len(old) > 1 else 'its'} nominal figures here are not those of "
        "\"This version's runs\"; the other controllers' are, to the last bit.",
        "",
    ]


def delay_margin() -> list[str]:
    out = [
        "## Delay margin",
        "",
        "`emla-cosim sensitivity scenarios/paper.toml --interface INTERFACE --workers 1 --out "
        "docs/results/sensitivity/INTERFACE`: each controller with 0, 1, 2 and 5 ms of extra "
        "command delay (`--extra-delay`, docs/cosim.md) on the paper scenario.",
        "",
    ]
    for itf in INTERFACES:
        doc = _sens(itf)
        if doc is None:
            continue
        table = (RES / "sensitivity" / itf / "delays.md").read_text().strip()
        out += [f"**{itf} interface**", "", *_stale(itf, doc), table, ""]
    return out + held_at_one_ms()


#: the scenarios that change one rule of the paper scenario's voltage interface and run it
#: with 1 ms more delay: their committed metrics (docs/tuning.md, "Delay margin")
ONE_MS_MORE = (
    ("voltage_2khz", "sampled at 2 kHz, the committed gains and bounds"),
    ("wide_current_bounds", "1 kHz, rho_3 = 90 A and rho_4 = 40 A, gains tuned for them"),
)


def held_at_one_ms() -> list[str]:
    """The voltage interface with 1 ms more delay under each changed rule."""
    rows = []
    for name, what in ONE_MS_MORE:
        path = RES / name / f"{name}_metrics.json"
        if not path.exists():
            continue
        doc = json.loads(path.read_text())
        for c in LABEL:
            if c not in doc:
                continue
            m = doc[c]["metrics"]
            peaks = ", ".join(f"{m[f'peak_e{j}_over_rho{j}']:.2f}" for j in (1, 3, 4))
            rms = " / ".join(
                f"{m[f'position_error_{w}'] * 1e3:.3g}" for w in ("unloaded", "loaded")
            )
            rows.append(
                f"| `{name}.toml`: {what} | {LABEL[c]} | {rms} | {m['constraint_events']} "
                f"| {peaks} |"
            )
    if not rows:
        return []
    return [
        "**The voltage interface with 1 ms more, under a changed rule.** At the paper's 1 kHz "
        "with its bounds the DRS-BLF leaves them (above). Each scenario below changes one "
        "rule and runs the paper scenario with `extra_delay = 0.001` (`emla-cosim run "
        "scenarios/NAME.toml --no-plots --out results/NAME`, its metrics copied to "
        "`docs/results/NAME/`; `wide_current_bounds` from its study, docs/tuning.md).",
        "",
        "| scenario | controller | position RMS unloaded / loaded (mm) | events "
        "| peak e_1, e_3, e_4 over rho |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ]


def assumptions() -> list[str]:
    out = [
        "## Which assumption decides each row",
        "",
        "The same command: each unreferenced plant value at the two ends of its stated range "
        "(docs/sensitivity.md), one at a time. Per row and controller: the nominal figure, "
        "then the two factors that move it most, with the change at the low / high end of "
        "their ranges. The full tables are `docs/results/sensitivity/INTERFACE/sensitivity.md`, "
        "the tornado charts `tornado_<row>.png` beside them.",
        "",
    ]
    for itf in INTERFACES:
        doc = _sens(itf)
        if doc is None:
            continue
        from cosim.studies.sensitivity import ROWS, changes

        cs = [c for c in LABEL if c in doc["results"]]
        out += [
            f"**{itf} interface**",
            "",
            *_stale(itf, doc),
            "| row | " + " | ".join(LABEL[c] for c in cs) + " |",
            "|---|" + "---|" * len(cs),
        ]
        for row, label in ROWS:
            ch = changes(doc, row)
            cells = []
            for c in cs:
                nom = doc["results"][c].get("", {}).get("nominal", {}).get(row, math.nan)
                reach = sorted(
                    ch[c].items(),
                    key=lambda kv: -max(abs(v) if math.isfinite(v) else 0.0 for v in kv[1]),
                )[:2]
                parts = [f"{n} {_pct(lo)} / {_pct(hi)}" for n, (lo, hi) in reach if _moves(lo, hi)]
                cells.append(f"{_fmt(nom)}: " + ("; ".join(parts) or "none over 1 %"))
            out.append(f"| {label} | " + " | ".join(cells) + " |")
        charts = ", ".join(
            f"[{row}](results/sensitivity/{itf}/tornado_{row}.png)" for row, _ in ROWS
        )
        out += ["", f"Charts: {charts}", ""]
    return out


def _pct(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{100 * x:+.0f} %"


def _moves(lo: float, hi: float) -> bool:
    return any(math.isfinite(v) and abs(v) >= 0.01 for v in (lo, hi))


def caps() -> list[str]:
    g = _load(RES / "relaxed_caps" / "torque" / "drs-blf_gains.json")
    m = _load(RES / "relaxed_caps" / "torque" / "paper_metrics.json")
    base = _load(RES / "run" / "torque" / "paper_metrics.json")
    committed = _load(REPO / "cosim" / "params" / "torque" / "drs-blf_gains.json")
    if not (g and m and base and committed):
        return []
    out = [
        "## The gain caps relaxed (torque interface)",
        "",
        f"`{g['command']}` (the winning gains' files copied to "
        "`docs/results/relaxed_caps/torque/`), then `emla-cosim run scenarios/paper.toml "
        "--interface torque --controller drs-blf --gains "
        "docs/results/relaxed_caps/torque/drs-blf_gains.json --no-plots --out "
        "results/relaxed` and its `paper_metrics.json` copied beside: the DRS-BLF's "
        "epsilon_1, epsilon_2 searched up to their stability limits over the gain margin "
        "(507 /s and 21 900 N m s/m) instead of the feasibility caps (10 /s and 3920 N m s/m).",
        "",
        "| figure | committed (caps) | caps relaxed |",
        "|---|---|---|",
    ]
    for key, label in (("epsilon_1", "epsilon_1 (1/s)"), ("epsilon_2", "epsilon_2 (N m s/m)")):
        out.append(
            f"| {label} | {_fmt(committed['parameters'][key])} | {_fmt(g['parameters'][key])} |"
        )
    out.append(f"| tuning cost | {_fmt(committed['cost'])} | {_fmt(g['cost'])} |")
    for key, label, scale in RUN_ROWS[:4] + RUN_ROWS[8:12]:
        out.append(
            f"| {label} | {_fmt(base['drs-blf']['metrics'].get(key), scale)} | "
            f"{_fmt(m['drs-blf']['metrics'].get(key), scale)} |"
        )
    return out + [""]


def rig() -> list[str]:
    doc = _load(RES / "rig" / "rig_metrics.json")
    if doc is None:
        return []
    return [
        "## The rig's measurement chain (scenarios/rig.toml)",
        "",
        "`emla-cosim check scenarios/rig.toml --out results/rig`, then `cp "
        "results/rig/rig_metrics.json docs/results/rig/`: the paper's experiment with the "
        "rig's chain (the position one sample late with 1 LSB of noise, the velocity the "
        "linear sensor differenced over one sample; scenarios/rig.toml says which is the "
        "paper's and which assumed), torque interface, the committed gains. Against the "
        "torque-interface run above: the measured rows are the chain's, the true rows the rod's.",
        "",
        *_metrics_table(doc),
        "",
    ]


def sections() -> list[str]:
    return runs() + delay_margin() + assumptions() + caps() + rig()


def margin_section(interface: str, tuned: dict) -> list:
    """Each committed loop gain against its sampled-data stability limit (Jacobi)."""
    from cosim.design.stability import GAIN_MARGIN, margins
    from emla_spec import registry

    out = [
        f"Loop gains against their sampled-data stability limits ({interface} interface, "
        "Jacobi; `cosim.design.stability`, docs/controller.md): the tuner keeps every ratio at "
        f"most 1/{GAIN_MARGIN:g}. The last two columns are the same loop with one more "
        "sample (1 ms) of command delay (`extra=1`), the delay margin's: a ratio there above "
        f"1/{GAIN_MARGIN:g} is a gain that keeps less than the gain margin with it, above 1 one "
        "that makes that loop unstable.",
        "",
        "| controller | gain | value | limit | ratio | limit at +1 ms | ratio at +1 ms |",
        "|---|---|---|---|---|---|---|",
    ]
    for c, d in tuned.items():
        itf = registry.interface(interface)
        now = margins(c, d["parameters"], algorithm="jacobi", interface=itf)
        later = margins(c, d["parameters"], algorithm="jacobi", interface=itf, extra=1)
        for a, b in zip(now, later, strict=True):
            out.append(
                f"| {LABEL[c]} | {a.name} | {a.value:.4g} | {a.limit:.4g} | {a.ratio:.3f} | "
                f"{b.limit:.4g} | {b.ratio:.3f} |"
            )
    out.append("")
    return out


def box_edges_section(interface: str, tuned: dict) -> list:
    """The committed gains that sit on an end of the box their tuning searched (within
    ``AT_EDGE`` of it in Jaya's coordinates): set by the box or its cap, not by the loop.
    The boxes are ``tune``'s (``search_boxes``: the gains file's tuning scenario, the
    file's other values held), what a new tuning records in its gains file's ``search``
    entry."""
    from cosim.experiment.scenario import load_scenario
    from cosim.tuning.tune import AT_EDGE, box_edges, search_boxes
    from emla_spec import registry

    itf = registry.interface(interface)
    out = [
        f"Gains on an end of their search box ({interface} interface; "
        "`cosim.design.boxes.default_bounds` for the tuning scenario, docs/tuning.md, "
        '"The loop\'s timing and the search boxes"): within '
        f"{100 * AT_EDGE:g} % of the box's top or bottom, the box "
        "or its cap chose the gain, not the loop.",
        "",
        "| controller | at the top | at the bottom |",
        "|---|---|---|",
    ]
    for c, d in tuned.items():
        scn = load_scenario(REPO / d["scenario"], interface=itf)
        names = registry.controller(c).gain_names(itf)
        g = d["parameters"]
        fixed = {**scn.controller_parameters.get(c, {}), **g}
        box = search_boxes(scn, c, names, fixed=fixed, algorithm=scn.algorithm)
        edges = box_edges({n: box[n].unit(g[n]) for n in names})
        top = ", ".join(n for n in names if edges.get(n) == "top") or "none"
        bottom = ", ".join(n for n in names if edges.get(n) == "bottom") or "none"
        out.append(f"| {LABEL[c]} | {top} | {bottom} |")
    out.append("")
    return out


def zero_delay_section() -> list:
    zd = RES / "zero_delay_tuning"
    runs = {a: zd / f"paper_{a}_metrics.json" for a in ("jacobi", "gauss-seidel")}
    if not all(p.exists() for p in runs.values()):
        return []
    docs = {a: json.loads(runs[a].read_text()) for a in runs}
    out = [
        "## What the zero-delay idealisation hides (voltage interface)",
        "",
        "The tunings this project shipped before the drive's one-sample delay became the "
        "default (`docs/results/zero_delay_tuning/<controller>_gains.json`: tuned in the "
        "Gauss-Seidel loop), run in both timings: `emla-cosim run --interface voltage "
        "--gains docs/results/zero_delay_tuning/drs-blf_gains.json --gains "
        "docs/results/zero_delay_tuning/pid_gains.json --algorithm ALGORITHM --no-plots "
        "--out results/zd-ALGORITHM`. Without the delay they look fine; with it, as in "
        "every FMI host and on the drive, both current loops are beyond their "
        "sampled-data limit.",
        "",
        "| figure | DRS-BLF, Jacobi | DRS-BLF, Gauss-Seidel | PID, Jacobi | PID, Gauss-Seidel |",
        "|---|---|---|---|---|",
    ]
    for key, label in (
        ("position_error_unloaded", "position error, unloaded (m)"),
        ("position_error_loaded", "position error, loaded (m)"),
        ("share_u_q_at_limit", "u_q at its limit (share)"),
        ("rms_step_change_u_q", "RMS step of u_q (V)"),
        ("constraint_events", "constraint events"),
    ):
        cells = [
            _fmt(docs[a][c]["metrics"].get(key, math.nan)) if c in docs[a] else "-"
            for c in ("drs-blf", "pid")
            for a in ("jacobi", "gauss-seidel")
        ]
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    return out + [""]
