"""Which assumption decides the answer: the table's rows with each unreferenced plant value
moved over a stated plausible range (``emla-cosim sensitivity``, docs/sensitivity.md).

For each factor of ``FACTORS`` and each controller of the scenario the paper scenario
runs twice more, with the factor at the low and at the high end of its range (every other
value at the scenario's), through the direct loop (``cosim.tuning.direct.loop_result``:
the FMU run's recording to the last bit) on the workers.  The change of each Table II row
against the nominal run is drawn as one tornado chart per row (``plot_tornado``) and
written as a table (``format_table``) and as JSON.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cosim.base.errors import CosimError
from cosim.base.fsio import check_output_dir, write_text
from cosim.experiment.runner import barrier_parameters, rho_of
from cosim.experiment.scenario import load_scenario
from cosim.results import metrics as M
from cosim.results.table import TABLE_ROWS
from cosim.tuning.executor import Executor


class SensitivityError(CosimError):
    """A sensitivity range or factor that cannot be used."""


@dataclass(frozen=True)
class Factor:
    """One assumption: the plant values it sets at a point ``v`` of its range.

    ``scale``: the range is a factor on the scenario's values of ``fields`` (friction: the
    three friction forces together); otherwise ``v`` is the value of ``fields[0]``.
    ``extra``: values set with it (the screw stiffness needs the two-mass model);
    ``damping_ratio``: the value is the screw's stiffness, and its damping ``d_screw``
    follows as sqrt(k), keeping the scenario's damping ratio."""

    name: str
    fields: tuple[str, ...]
    low: float
    high: float
    why: str
    scale: bool = False
    extra: dict[str, Any] = field(default_factory=dict)
    damping_ratio: bool = False

    def values(self, v: float, nominal: dict[str, Any]) -> dict[str, Any]:
        if self.scale:
            out = {f: float(nominal[f]) * v for f in self.fields}
        else:
            out = {self.fields[0]: v}
        if self.damping_ratio:  # d = 2 zeta sqrt(k M): d ~ sqrt(k) keeps zeta
            out["d_screw"] = float(nominal["d_screw"]) * math.sqrt(v / float(nominal["k_screw"]))
        out.update(self.extra)
        return out


#: the unreferenced values of the plant (docs/parameters.md) and their plausible ranges
FACTORS = (
    Factor(
        "friction",
        ("F_coulomb", "F_static", "b_visc"),
        1 / 3,
        3.0,
        "friction forces x1/3..x3: no source; a preloaded screw with seals spans this",
        scale=True,
    ),
    Factor("eta_drive", ("eta_drive",), 0.80, 0.95, "forward efficiency of screw + gears"),
    Factor("eta_back", ("eta_back",), 0.60, 0.90, "back-drive efficiency of screw + gears"),
    Factor("n_gear", ("n_gear",), 5.0, 8.0, "gear ratio: two-stage gearboxes of this size"),
    Factor("lead", ("lead",), 0.005, 0.020, "ball-screw lead: the common 5-20 mm"),
    Factor(
        "k_screw",
        ("k_screw",),
        1.0e8,
        3.0e8,
        "axial stiffness with the two-mass model on (nominal: rigid)",
        extra={"compliance": True},
        damping_ratio=True,
    ),
    Factor("u_deadtime", ("u_deadtime",), 0.0, 2.0, "inverter dead-time drop, x0..x2", scale=True),
    Factor(
        "sensor_noise",
        ("x_noise", "v_noise", "i_noise"),
        0.0,
        3.0,
        "sensor noise x0..x3",
        scale=True,
    ),
    Factor("extra_delay", ("extra_delay",), 0.0, 0.001, "extra command delay 0..1 ms"),
    Factor(
        "backlash",
        ("backlash",),
        5.0e-6,
        5.0e-5,
        "axial play 5..50 um at the rod, the two-mass model on (nominal: rigid, none)",
        extra={"compliance": True},
    ),
)
#: the rows of the charts: the paper's Table II over our windows
ROWS = tuple((key, label) for key, label, _ in TABLE_ROWS)


def factor(name: str) -> Factor:
    for f in FACTORS:
        if f.name == name:
            return f
    raise SensitivityError(
        f"unknown factor {name!r}: expected one of {', '.join(f.name for f in FACTORS)}"
    )


def with_range(f: Factor, low: float, high: float) -> Factor:
    """``f`` over [low, high], checked: finite, low < high, and inside the declared bounds
    of the plant values it sets (an ``EmlaParameters`` with each end must be valid)."""
    from dataclasses import replace

    from plant_model import EmlaParameters

    for end, v in (("low", low), ("high", high)):
        if not math.isfinite(v):
            raise SensitivityError(f"--range {f.name}: {end} = {v!r} is not a finite number")
    if not low < high:
        raise SensitivityError(
            f"--range {f.name}={low!r}:{high!r}: inverted or empty (expected low < high)"
        )
    g = replace(f, low=float(low), high=float(high))
    nominal = _defaults()
    for v in (g.low, g.high):
        try:
            EmlaParameters(**{**nominal, **g.values(v, nominal)})
        except ValueError as exc:
            raise SensitivityError(
                f"--range {f.name}={low!r}:{high!r}: {v!r} is outside the parameter's "
                f"declared bounds ({exc})"
            ) from None
    return g


def parse_range(text: str) -> tuple[str, float, float]:
    """``NAME=LOW:HIGH`` of ``--range``."""
    name, sep, rng = text.partition("=")
    lo, sep2, hi = rng.partition(":")
    try:
        if not (sep and sep2):
            raise ValueError
        return name.strip(), float(lo), float(hi)
    except ValueError:
        raise SensitivityError(
            f"--range {text!r}: expected NAME=LOW:HIGH, e.g. friction=0.5:2"
        ) from None


def _defaults() -> dict[str, Any]:
    from dataclasses import asdict

    from plant_model import EmlaParameters

    return asdict(EmlaParameters())


@dataclass(frozen=True)
class Point:
    """One run: a controller with the plant values ``plant`` over the scenario's."""

    scenario: str
    interface: str
    controller: str
    factor: str  # "" for the nominal run
    end: str  # "low", "high" or "nominal"
    plant: tuple = ()


def run_point(p: Point) -> dict[str, Any]:
    """The figures of one run (``cosim.results.metrics.compute``), or {"error": why}."""
    from cosim.base.errors import SimulationAborted
    from cosim.tuning.direct import loop_result

    scn = load_scenario(p.scenario, interface=p.interface)
    scn.plant.update(dict(p.plant))
    t0 = time.perf_counter()
    try:
        res, _ = loop_result(scn, p.controller)
    except (SimulationAborted, ValueError) as exc:
        return {"error": str(exc).splitlines()[0][:300]}
    m = M.compute(
        res,
        rho=rho_of(scn, p.controller),
        windows=scn.windows,
        drs_blf=barrier_parameters(scn, p.controller),
    )
    m["wall_s"] = time.perf_counter() - t0
    return m


#: the extra delays of the delay-margin table (``--delays``) [s]
DELAYS = (0.0, 0.001, 0.002, 0.005)


def plan(scenario, interface, controllers, factors, delays=DELAYS) -> list[Point]:
    """The nominal run, the two ends of every factor and each extra delay of ``delays``
    (0 is the nominal run), for each controller."""
    scn = load_scenario(scenario, interface=interface)
    if scn.components:
        raise SensitivityError(
            f"scenario {scenario}: the sensitivity study runs our closed loop only "
            f"(it replaces {', '.join(sorted(scn.components))})"
        )
    nominal = {**_defaults(), **scn.plant}
    points = []
    for c in controllers:
        points.append(Point(str(scenario), scn.interface.key, c, "", "nominal"))
        for f in factors:
            for end, v in (("low", f.low), ("high", f.high)):
                vals = tuple(sorted(f.values(v, nominal).items()))
                points.append(Point(str(scenario), scn.interface.key, c, f.name, end, vals))
        for d in delays:
            if d:
                scn.set_extra_delay(d, "--delays")  # whole steps >= 0, checked here
                vals = (("extra_delay", float(d)),)
                points.append(Point(str(scenario), scn.interface.key, c, "delay", repr(d), vals))
    return points


def run_sensitivity(
    scenario,
    *,
    interface=None,
    controllers=None,
    factors=FACTORS,
    workers: int = 1,
    scheduler: str | None = None,
    progress=print,
    delays=DELAYS,
    reuse: dict | None = None,
) -> dict[str, Any]:
    """Every point of ``plan`` on the workers -> {"points": [...], "results": {...}}:
    results[controller][factor][end] = the run's figures (nominal under factor "").

    ``reuse``: an earlier study's document (``load_study``); a point it holds is taken from
    it instead of run again, under the rule of ``reused_point``."""
    scn = load_scenario(scenario, interface=interface)
    controllers = list(controllers or scn.controllers)
    points = plan(scenario, interface, controllers, factors, delays)
    out: dict[str, Any] = {c: {} for c in controllers}
    t0 = time.perf_counter()
    done = 0

    def record(batch, results) -> None:
        nonlocal done
        for p, m in zip(batch, results, strict=True):
            out[p.controller].setdefault(p.factor, {})[p.end] = m
            done += 1
            if progress is not None:
                progress(
                    f"sensitivity {done}/{len(points)}: {p.controller} "
                    f"{p.factor or 'nominal'} {p.end if p.factor else ''}"
                    f"{' (reused)' if m.get('reused') else ''} ({time.perf_counter() - t0:.0f} s)"
                )

    with Executor(workers=workers, scheduler=scheduler) as ex:
        if reuse is None:
            record(points, ex.imap(run_point, points))
        else:  # the nominal runs first: they decide which earlier points still hold
            nominal = [p for p in points if not p.factor]
            record(nominal, ex.imap(run_point, nominal))
            rest = [p for p in points if p.factor]
            earlier = [
                reused_point(reuse, p, out[p.controller][""]["nominal"], factors) for p in rest
            ]
            record([p for p, m in zip(rest, earlier, strict=True) if m], [m for m in earlier if m])
            todo = [p for p, m in zip(rest, earlier, strict=True) if m is None]
            record(todo, ex.imap(run_point, todo))
    return {
        "scenario": str(scenario),
        "interface": scn.interface.key,
        "factors": [
            {
                "name": f.name,
                "fields": list(f.fields),
                "low": f.low,
                "high": f.high,
                "scale": f.scale,
                "extra": dict(f.extra),
                "why": f.why,
            }
            for f in factors
        ],  # fmt: skip
        "delays": [float(d) for d in delays],
        "results": out,
    }


#: the figures that are not the simulation's own (left out of the nominal comparison)
_NOT_FIGURES = ("wall_s", "reused")


def load_study(path, scenario, interface: str) -> dict:
    """The document of an earlier ``sensitivity.json`` for ``--reuse``: refused unless it is
    a study of the same scenario file and interface."""
    try:
        doc = json.loads(Path(path).read_text())
        earlier = (doc["scenario"], doc["interface"], doc["factors"], doc["results"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SensitivityError(f"--reuse {path}: not a sensitivity study ({exc})") from None
    if Path(earlier[0]).resolve() != Path(scenario).resolve() or earlier[1] != interface:
        raise SensitivityError(
            f"--reuse {path}: a study of {earlier[0]} ({earlier[1]} interface), "
            f"not of {scenario} ({interface} interface)"
        )
    return doc


def reused_point(doc: dict, p: Point, nominal_now: dict, factors) -> dict | None:
    """The earlier study's figures of ``p``, or None where ``p`` must run.  A point is
    reused only when (1) the controller's nominal run of this study reproduces the earlier
    nominal figures exactly, so the model, the gains and the scenario still give the same
    loop, and (2) the earlier study ran the same point: the same factor with the same
    range, or the same extra delay.  The reused figures carry ``"reused": true``."""
    by_factor = doc["results"].get(p.controller, {})
    before = by_factor.get("", {}).get("nominal", {})
    now = json.loads(json.dumps(nominal_now, default=float))  # as the earlier one was stored
    strip = lambda m: {k: v for k, v in m.items() if k not in _NOT_FIGURES}  # noqa: E731
    # NaN is a figure too (a row with no samples): compared by its text, like the file's
    if json.dumps(strip(before), sort_keys=True) != json.dumps(strip(now), sort_keys=True):
        return None
    if p.factor == "delay":
        same = float(p.end) in [float(d) for d in doc.get("delays", ())]
    else:
        f = next(g for g in factors if g.name == p.factor)
        same = any(
            g.get("name") == f.name
            and list(g.get("fields", ())) == list(f.fields)
            and g.get("scale") == f.scale
            and (g.get("low"), g.get("high")) == (f.low, f.high)
            and g.get("extra", f.extra) == f.extra
            for g in doc["factors"]
        )
    m = by_factor.get(p.factor, {}).get(p.end) if same else None
    if not m or "error" in m:
        return None
    return {**m, "reused": True}


def changes(doc: dict, row: str) -> dict[str, dict[str, tuple[float, float]]]:
    """{controller: {factor: (relative change at low, at high)}} of one row against the
    nominal run (NaN where a run failed or the nominal figure is 0)."""
    out: dict[str, dict[str, tuple[float, float]]] = {}
    for c, by_factor in doc["results"].items():
        nom = by_factor.get("", {}).get("nominal", {}).get(row, math.nan)
        out[c] = {}
        for f in doc["factors"]:
            ends = by_factor.get(f["name"], {})
            rel = []
            for end in ("low", "high"):
                v = ends.get(end, {}).get(row, math.nan)
                rel.append((v - nom) / abs(nom) if nom else math.nan)
            out[c][f["name"]] = (rel[0], rel[1])
    return out


def format_table(doc: dict) -> str:
    """Markdown: per row and controller, the nominal figure and each factor's change (%)
    at its low / high end."""
    names = [f["name"] for f in doc["factors"]]
    lines = []
    for row, label in ROWS:
        ch = changes(doc, row)
        lines += [f"### {label}", "", "| controller | nominal | " + " | ".join(names) + " |"]
        lines.append("|---|---|" + "---|" * len(names))
        for c, by in ch.items():
            nom = doc["results"][c].get("", {}).get("nominal", {}).get(row, math.nan)
            cells = [f"{_pct(by[n][0])} / {_pct(by[n][1])}" for n in names]
            lines.append(f"| {c} | {nom:.4g} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def delay_table(doc: dict) -> str:
    """Markdown: each controller's figures at each extra delay (the delay margin)."""
    keys = (
        ("position_error_loaded", "position RMS, loaded (mm)", 1e3),
        ("position_error_unloaded", "position RMS, unloaded (mm)", 1e3),
        ("torque_effort_loaded", "air-gap torque RMS, loaded (N m)", 1.0),
        ("constraint_events", "constraint events (the law's own e_j)", 1.0),
        ("tracking_events", "tracking-bound events", 1.0),
    )
    delays = doc.get("delays", [])
    lines = [
        "| controller | figure | " + " | ".join(f"+{1e3 * d:g} ms" for d in delays) + " |",
        "|---|---|" + "---|" * len(delays),
    ]
    for c, by in doc["results"].items():
        runs = [
            by.get("", {}).get("nominal", {}) if not d else by.get("delay", {}).get(repr(d), {})
            for d in delays
        ]
        for key, label, scale in keys:
            cells = []
            for m in runs:
                v = m.get(key, math.nan) if "error" not in m else math.nan
                if "error" in m:
                    cells.append("failed")
                elif key.endswith("events") and math.isfinite(v):
                    cells.append(f"{int(v)}")
                else:
                    cells.append(f"{scale * v:.4g}")
            lines.append(f"| {c} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _pct(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{100 * x:+.0f} %"


def plot_tornado(doc: dict, out_dir: Path) -> list[Path]:
    """One tornado chart per row (a panel per controller, factors sorted by their reach)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    from cosim.results.styles import styles

    paths = []
    for row, label in ROWS:
        ch = changes(doc, row)
        ctrls = list(ch)
        colors = {c: s["color"] for c, s in styles(ctrls).items()}
        fig, axes = plt.subplots(
            1, len(ctrls), figsize=(max(6.0, 4.2 * len(ctrls)), 3.8), squeeze=False
        )
        for ax, c in zip(axes[0], ctrls, strict=True):
            items = sorted(
                ch[c].items(),
                key=lambda kv: max(abs(v) if math.isfinite(v) else 0.0 for v in kv[1]),
            )
            for i, (_, (lo, hi)) in enumerate(items):
                for v, hatch in ((lo, ""), (hi, "//")):
                    if math.isfinite(v):
                        ax.barh(i, 100 * v, color=colors[c], alpha=0.75, hatch=hatch)
            ax.set_yticks(range(len(items)), [n for n, _ in items], fontsize=8)
            ax.axvline(0, color="k", lw=0.8)
            # linear within +-10 %, logarithmic beyond (a broken run is +1000s of %)
            ax.set_xscale("symlog", linthresh=10)
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.tick_params(axis="x", labelsize=8)
            ax.set_xlabel("change against nominal (%)")
            ax.set_title(c, fontsize=9)
        fig.suptitle(
            f"{label}, {doc['interface']} interface\n"
            "each factor at the low end of its range (plain) and the high end (hatched)",
            fontsize=9,
        )
        fig.tight_layout()
        path = Path(out_dir) / f"tornado_{row}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def write_outputs(doc: dict, out_dir) -> dict[str, Path]:
    out = check_output_dir(out_dir, "--out")
    write_text(out / "sensitivity.json", json.dumps(doc, indent=1, default=float))
    write_text(out / "sensitivity.md", format_table(doc))
    write_text(out / "delays.md", delay_table(doc))
    return {
        "json": out / "sensitivity.json",
        "table": out / "sensitivity.md",
        "delays": out / "delays.md",
    }
