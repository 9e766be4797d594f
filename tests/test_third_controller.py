"""Adding a controller is one new module plus one registry line.

A trivial third controller, a P-only position loop on the q voltage (u_q = k_e K_x
(x_ref - x): the speed K_x (x_ref - x) through the back-EMF constant k_e, u_d = 0), is
defined here: its module (parameter dataclass from the parameter
declarations, core law, linear law, design, search boxes) and its FMU script are written
into a temporary package, the FMU is built with the project's build, and the controller is
registered with one ``emla_spec.registry.register`` call.  It then runs through the same
commands as the product's two: run (``cosim.experiment.runner.run_scenario``), check (the
scenario's criteria, and ``emla-cosim check``) and tune (``cosim.tuning.tune``), and the
stability module's margin check asks it for its linear law.
"""

from __future__ import annotations

import shutil
import sys
import textwrap

import pytest

from cosim.design.catalog import Design, register_design, unregister_design
from emla_spec import registry

CORE = '''
"""A P-only position loop on the q voltage: u_q = Sat(k_e K_x (x_ref - x)), u_d = 0."""

from dataclasses import dataclass

from emla_spec.paramspec import check_fields, param

GAINS = ("K_x",)


@dataclass(frozen=True)
class POnlyParameters:
    K_x: float = param(20.0, unit="1/s", bounds="> 0",
                       description="Position gain, speed per metre (> 0)", source="test")
    k_e: float = param(3033.0, unit="V.s/m", bounds="> 0",
                       description="Back-EMF constant the speed is scaled by", source="test")
    u_q_max: float = param(300.0, unit="V", bounds="> 0",
                           description="q voltage limit (> 0)", source="test")
    step_size: float = param(1e-3, unit="s", bounds="> 0", description="Sample time",
                             source="test")

    def __post_init__(self):
        check_fields("P-only", self)


class POnlyController:
    def __init__(self, params=None):
        self.params = params if params is not None else POnlyParameters()
        self.reset()

    def reset(self):
        self.e = [0.0, 0.0, 0.0, 0.0]
        self.u_q = self.u_d = self.tau_ref = self.i_q_ref = 0.0

    def command(self, x_ref, v_ref, x, v, i_q, i_d):
        P = self.params
        u = P.k_e * P.K_x * (x_ref - x)
        self.u_q = max(-P.u_q_max, min(P.u_q_max, u))
        self.u_d = 0.0
        self.e = [x - x_ref, v - v_ref, i_q, i_d]
        return self.u_q, self.u_d

    def commit(self):
        pass

    def step(self, *inputs):
        out = self.command(*inputs)
        self.commit()
        return out

    def get_snapshot(self):
        return (tuple(self.e), self.u_q)

    def set_snapshot(self, snap):
        e, self.u_q = snap
        self.e = list(e)


def law(g, h, k_tau, interface="voltage"):
    import numpy as np

    C = np.array([[0.0, 0.0, 0.0, -g["k_e"] * g["K_x"]], [0.0, 0.0, 0.0, 0.0]])
    return C, np.zeros((0, 0)), np.zeros((0, 4))


def design(plant=None, h=1e-3, algorithm="jacobi", params=None, interface="voltage"):
    return {"K_x": 20.0}


def boxes(names, design, top, interface="voltage"):
    return {n: (top(n) / 100.0, top(n)) for n in names}
'''

FMU = '''
"""POnlyController FMU: the test's third controller."""

import fmu_src

fmu_src.use_bundled_packages(__file__, "emla_spec", "fmu_src", "p_only")

from fmu_src.controller_io import (  # noqa: E402
    INPUT_VARS, NOT_PARAMETERS, ControllerSlave, command_vars, parameter_vars)
from p_only import POnlyController as Core  # noqa: E402
from p_only import POnlyParameters  # noqa: E402

PARAMETERS = tuple(n for n in POnlyParameters.__dataclass_fields__ if n not in NOT_PARAMETERS)
READERS = {"u_q": "u_q", "u_d": "u_d", "tau_ref": "tau_ref", "i_q_ref": "i_q_ref",
           **{f"e_{j}": ("e", j - 1) for j in (1, 2, 3, 4)}}
TABLE = (*INPUT_VARS, *command_vars(e_2_depends=("v_ref", "v")),
         *parameter_vars(POnlyParameters))


class POnlyController(ControllerSlave):
    TABLE = TABLE
    READERS = READERS
    SUBSTEPS = False
    description = "P-only position loop (test controller)"

    def _build(self):
        return Core(POnlyParameters(**{n: getattr(self, n) for n in PARAMETERS},
                                    step_size=self._h))
'''

SCENARIO = """
name = "p_only"
duration = 2.0
controllers = ["p-only"]

[trajectory]
waypoints = "0:0.05; 0.5:0.05; 1.5:0.06; 2:0.06"

[load]
kind = "none"

[plant]
x0 = 0.05
seed = 1

[metrics]
convergence = [0.0, 0.5]
unloaded = [0.5, 2.0]

[criteria]
max_abs_e1 = 0.005
"""


@pytest.fixture(scope="module")
def third(fmu_dir, tmp_path_factory):
    """The P-only controller built and registered; unregistered afterwards."""
    from fmu_build import build_fmu

    root = tmp_path_factory.mktemp("third")
    pkg = root / "p_only"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent(CORE))
    script = root / "p_only_fmu.py"
    script.write_text(textwrap.dedent(FMU))
    fmus = root / "fmus"
    fmus.mkdir()
    for f in fmu_dir.glob("*.fmu"):
        shutil.copy2(f, fmus / f.name)
    sys.path.insert(0, str(root))
    try:
        build_fmu(script, fmus, project_files=[pkg])
        entry = registry.register(
            registry.Controller(
                "p-only",
                "P-only",
                "POnlyController",
                core="p_only:POnlyController",
                parameters="p_only:POnlyParameters",
                gains="p_only:GAINS",
                limited=("K_x",),
                law_parameters=("k_e",),
            )
        )
        import p_only

        # the layer that owns designs registers the new law's (emla_spec names none)
        register_design("p-only", Design(p_only.law, p_only.design, p_only.boxes))
        scenario = root / "p_only.toml"
        scenario.write_text(textwrap.dedent(SCENARIO))
        yield entry, fmus, scenario
    finally:
        if "p-only" in registry.CONTROLLER_KEYS:
            registry.unregister("p-only")
        unregister_design("p-only")
        sys.path.remove(str(root))


def test_registered_controller_is_offered_everywhere(third):
    from cosim.cli import build_parser

    assert "p-only" in registry.CONTROLLER_KEYS
    assert registry.LABELS["p-only"] == "P-only"
    args = build_parser().parse_args(["tune", "--controller", "p-only"])
    assert args.controller == "p-only"


def test_run_and_check(third, tmp_path):
    from cosim.experiment.runner import run_scenario
    from cosim.experiment.scenario import load_scenario

    _, fmus, scenario = third
    scn = load_scenario(scenario)
    out = run_scenario(scn, fmus, tmp_path, progress=False)
    rec, figs, failed = out["p-only"]
    assert rec["plant.x"].shape == rec["time"].shape
    # the loop tracks the 10 mm move: it is a working controller, not a placeholder
    assert figs["max_abs_e1"] < 0.005
    assert failed == []
    # a criterion it cannot meet fails: the check is real
    scn.criteria["max_abs_e1"] = 1e-7
    assert run_scenario(scn, fmus, None, progress=False)["p-only"][2]


def test_check_command(third, capsys):
    from cosim.cli import main

    _, fmus, scenario = third
    rc = main(["check", str(scenario), "--fmu-dir", str(fmus)])
    assert rc == 0, capsys.readouterr()
    assert "PASS" in capsys.readouterr().out


def test_stability_and_tune(third, tmp_path):
    from cosim.design.boxes import default_bounds, margin_ok
    from cosim.design.stability import margins
    from cosim.tuning.tune import tune

    _, fmus, scenario = third
    (m,) = margins("p-only", {"K_x": 20.0})
    assert m.name == "K_x" and 0 < m.ratio < 1.0
    assert not margin_ok("p-only", {"K_x": m.limit}, "jacobi")
    box = default_bounds("p-only")["K_x"]
    assert box.hi == pytest.approx(m.limit / 2.0, rel=1e-5)
    result, names = tune(
        scenario,
        "p-only",
        fmus,
        population=3,
        generations=1,
        seed=1,
        progress=False,
        checkpoint=tmp_path / "ck.json",
    )
    assert names == ("K_x",)
    assert box.lo <= result.x[0] <= box.hi
    assert result.n_evaluations == 6
    assert result.history[-1]["best_cost"] <= result.history[0]["best_cost"]
