"""What a tuning searches and what it reports of its winner: the search boxes and the
gain-margin check linearise the scenario's own plant ([plant] values), and the gains file
records each gain's box, the gains on an end of it, and the winner's cost split, so a
tuning that stalled outside the bounds is not reported as a result; a worker reads a
rewritten scenario again."""

from __future__ import annotations

import json
import math

import pytest

from cosim.design.boxes import default_bounds, margin_ok
from cosim.experiment.scenario import load_scenario
from cosim.experiment.toml_values import ScenarioError
from cosim.tuning.convergence import convergence_note
from cosim.tuning.objective import TuningSpec, cost_parts, evaluate
from cosim.tuning.outputs import write_outputs
from cosim.tuning.tune import tune
from emla_spec.registry import INTERFACES
from plant_model import EmlaParameters

VOLTAGE = INTERFACES["voltage"]
#: half the default q-axis inductance: the current loop's sampled-data limit about halves
L_Q = EmlaParameters().L_q / 2


def _scenario(tmp_path, name: str, plant: str, interface: str = "voltage", top: str = ""):
    p = tmp_path / f"{name}.toml"
    p.write_text(
        f'name = "{name}"\nduration = 1.5\ncontrollers = ["pid"]\ninterface = "{interface}"\n'
        f"{top}"
        '[trajectory]\nwaypoints = "0:0.05; 0.5:0.05; 1.5:0.06"\n'
        f"[plant]\nx0 = 0.045\nseed = 3\n{plant}"
    )
    return p


@pytest.fixture
def halved(tmp_path):
    return _scenario(tmp_path, "halved", f"L_q = {L_Q!r}\n")


@pytest.fixture
def nominal(tmp_path):
    return _scenario(tmp_path, "nominal", "")


def test_the_scenario_plant_is_its_values_without_the_start_position(halved):
    scn = load_scenario(halved)
    P = scn.plant_parameters()
    assert P.L_q == L_Q and P.seed == 3
    assert P.L_d == EmlaParameters().L_d  # the rest at the defaults
    assert scn.plant_parameters(torque_interface=True).torque_interface
    # x0 is the start position, not a model parameter: EmlaParameters has no such field
    assert "x0" not in EmlaParameters.__dataclass_fields__


def test_a_bad_plant_value_is_refused_at_load_naming_it(tmp_path):
    why = r"bad.toml: \[plant\] EMLA parameter L_q=-0.006 must be > 0"
    with pytest.raises(ScenarioError, match=why):
        load_scenario(_scenario(tmp_path, "bad", "L_q = -0.006\n"))


def test_the_boxes_of_a_tuning_are_those_of_the_scenarios_plant(fmu_dir, halved):
    res, names = tune(
        halved, "pid", fmu_dir, gains=["Kp_i"], population=2, generations=0, seed=1,
        progress=False,
    )  # fmt: skip
    P = load_scenario(halved).plant_parameters()
    own = default_bounds("pid", ["Kp_i"], plant=P, interface=VOLTAGE)["Kp_i"]
    default = default_bounds("pid", ["Kp_i"], interface=VOLTAGE)["Kp_i"]
    assert own.hi < 0.75 * default.hi  # the halved inductance's lower limit
    assert res.search["boxes"]["Kp_i"] == [own.lo, own.hi, "log"]
    assert own.lo <= res.x[0] <= own.hi


def test_the_gain_margin_check_is_that_of_the_scenarios_plant(fmu_dir, halved, nominal):
    """Kp_i at 0.9 of the default plant's top: inside the margin for the default plant,
    beyond it for the scenario's, so that candidate is refused without a simulation."""
    top = default_bounds("pid", ["Kp_i"], interface=VOLTAGE)["Kp_i"].hi
    g = 0.9 * top
    P = load_scenario(halved).plant_parameters()
    fixed = load_scenario(halved).controller_parameters.get("pid", {})
    assert margin_ok("pid", {**fixed, "Kp_i": g}, "jacobi", interface=VOLTAGE)
    assert not margin_ok("pid", {**fixed, "Kp_i": g}, "jacobi", plant=P, interface=VOLTAGE)

    def spec(path):
        return TuningSpec(str(path), "pid", ("Kp_i",), str(fmu_dir), boxes=((g, 2 * g, True),))

    refused = cost_parts(spec(halved), [0.0])
    assert refused["set_by"] == "the gain-margin check (not simulated)"
    assert math.isinf(refused["cost"])
    assert math.isinf(evaluate(spec(halved), [0.0]))
    simulated = cost_parts(spec(nominal), [0.0])
    assert simulated["set_by"] == "the loop" and math.isfinite(simulated["cost"])


def test_the_winners_cost_split_and_the_gains_on_their_box_ends(fmu_dir, tmp_path):
    torque = _scenario(tmp_path, "torque", "", interface="torque")
    res, names = tune(
        torque, "pid", fmu_dir, population=2, generations=1, seed=2,
        delay_margin=1, progress=False,
    )  # fmt: skip
    w = res.search["winner"]
    assert w["cost"] == res.cost  # the same runs, to the last bit
    assert w["tracking_term"] + w["constraint_terms"] == res.cost
    assert w["constraint_dominated"] == (w["constraint_terms"] > w["tracking_term"])
    assert w["set_by"] in ("the loop", "the loop with 1 more sample(s) of delay")
    assert set(res.search["boxes"]) == {"Kp_x", "Ki_x", "Kd_x"}
    for n, end in res.search["at_box_edge"].items():
        lo, hi, _ = res.search["boxes"][n]
        g = res.x[names.index(n)]
        assert (end == "top" and g >= hi * (lo / hi) ** 0.01) or (
            end == "bottom" and g <= lo * (hi / lo) ** 0.01
        )
    paths = write_outputs(res, names, "pid", tmp_path, command="test", seed=2, scenario=str(torque))
    assert json.loads(paths["gains"].read_text())["search"] == json.loads(json.dumps(res.search))


def test_a_stall_outside_the_bounds_is_said_so():
    stop = {"converged": True, "stopped_by": "stop rule", "improvement_last_fraction": 0.003}

    def winner(cost, constraint):
        return {
            "winner": {
                "cost": cost,
                "tracking_term": cost - constraint,
                "constraint_terms": constraint,
                "set_by": "the loop",
                "constraint_dominated": constraint > cost - constraint,
            }
        }

    plain = "converged, 0.3 % better over the last third"
    assert convergence_note(stop) == plain
    assert convergence_note(stop, winner(0.2, 0.0)) == plain
    # a little saturation (the torque interface's committed winners: 2 steps in 46 000)
    small = convergence_note(stop, winner(0.0352, 0.000435))
    assert small == plain + "; constraint terms 0.000435 of the cost 0.0352 (set by the loop)"
    stall = convergence_note(stop, winner(48.2, 47.9))
    assert stall == (
        plain + "; STALLED OUTSIDE THE BOUNDS: constraint terms 47.9 of the cost 48.2 "
        "(set by the loop), not a result"
    )


@pytest.mark.parametrize("loop", ["direct", "fmus"])
def test_a_scenario_rewritten_between_evaluations_is_read_again(fmu_dir, tmp_path, loop):
    """The worker keeps a loop per problem; a scenario file rewritten since (another run
    length here) gives the cost of the new file, not of the one first read."""
    from cosim.engine import workers

    path = _scenario(tmp_path, "rewritten", "", interface="torque")
    kp = default_bounds("pid", ["Kp_x"], interface=INTERFACES["torque"])["Kp_x"].hi / 4
    spec = TuningSpec(str(path), "pid", ("Kp_x",), str(fmu_dir), boxes=((kp, 2 * kp, True),),
                      loop=loop)  # fmt: skip
    try:
        first = evaluate(spec, [0.0])
        path.write_text(path.read_text().replace("duration = 1.5", "duration = 0.9"))
        second = evaluate(spec, [0.0])
        workers.close_all()
        fresh = evaluate(spec, [0.0])  # the rewritten file in a new worker
    finally:
        workers.close_all()
    assert math.isfinite(first) and second != first
    assert second == fresh


def test_the_boxes_and_margin_check_hold_the_scenarios_extra_delay(fmu_dir, tmp_path):
    """A scenario whose loop has 1 ms more delay is tuned in the boxes of that loop (the
    linearised loop with one more sample), and a gain stable only without it is refused
    without a simulation."""
    torque = INTERFACES["torque"]
    slow = _scenario(tmp_path, "slow", "", interface="torque", top="extra_delay = 0.001\n")
    res, _ = tune(
        slow, "pid", fmu_dir, gains=["Kd_x"], population=2, generations=0, seed=1,
        progress=False,
    )  # fmt: skip
    own = default_bounds("pid", ["Kd_x"], interface=torque, extra=1)["Kd_x"]
    nominal = default_bounds("pid", ["Kd_x"], interface=torque)["Kd_x"]
    assert own.hi < 0.8 * nominal.hi
    assert res.search["boxes"]["Kd_x"] == [own.lo, own.hi, "log"]
    g = 0.9 * nominal.hi
    fixed = load_scenario(slow).controller_parameters.get("pid", {})
    assert margin_ok("pid", {**fixed, "Kd_x": g}, "jacobi", interface=torque)
    assert not margin_ok("pid", {**fixed, "Kd_x": g}, "jacobi", interface=torque, extra=1)
    spec = TuningSpec(str(slow), "pid", ("Kd_x",), str(fmu_dir), boxes=((g, 2 * g, True),))
    assert cost_parts(spec, [0.0])["set_by"] == "the gain-margin check (not simulated)"


def test_the_results_page_names_the_committed_gains_on_their_caps():
    """docs/results.md's box-edge rows, recomputed as tune computes the boxes: the
    committed DRS-BLF gains have epsilon_1 and epsilon_2 on their caps in both interfaces
    (docs/tuning.md, "What the caps decide"), the PIDs none on an end."""
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(repo / "tools"))
    try:
        import results_assumptions
    finally:
        sys.path.remove(str(repo / "tools"))
    for itf, folder in (("voltage", "cosim/params"), ("torque", "cosim/params/torque")):
        tuned = {
            c: json.loads((repo / folder / f"{c}_gains.json").read_text())
            for c in ("drs-blf", "pid")
        }
        rows = "\n".join(results_assumptions.box_edges_section(itf, tuned))
        top = rows.split("| DRS-BLF | ")[1].split(" |")[0]
        assert "epsilon_1" in top and "epsilon_2" in top, rows
        assert "| PID | none | none |" in rows


def test_the_tuning_plot_labels_a_stall_outside_the_bounds():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cosim.tuning.jaya import minimize
    from cosim.tuning.outputs import _draw_curves

    def cost(u):
        return float(sum(u))

    box = [(0.0, 1.0), (0.0, 1.0)]
    runs = [minimize(cost, box, population=2, generations=1, seed=s) for s in (0, 1)]
    for r, dominated in zip(runs, (False, True), strict=True):
        r.stop = {"converged": True}
        r.search = {"winner": {"constraint_dominated": dominated}}
    fig, ax = plt.subplots()
    try:
        _draw_curves(ax, runs, ["seed 0", "seed 1"])
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
    finally:
        plt.close(fig)
    assert labels == ["seed 0 (converged)", "seed 1 (converged), outside the bounds"]


def test_the_results_page_marks_a_seed_that_stalled_outside_the_bounds(tmp_path, monkeypatch):
    """tools/results_md.py's seed column: "yes (outside the bounds)" for a seed whose
    gains file records a constraint-dominated winner."""
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(repo / "tools"))
    try:
        import results_md
    finally:
        sys.path.remove(str(repo / "tools"))
    (tmp_path / "seeds").mkdir()
    for k, dominated in ((1, False), (2, True)):
        doc = {
            "cost": 0.4 if k == 1 else 6.2,
            "evaluations": 330,
            "convergence": {"converged": True},
            "search": {"winner": {"constraint_dominated": dominated}},
        }
        (tmp_path / "seeds" / f"pid_seed{k}.json").write_text(json.dumps(doc))
    monkeypatch.setattr(results_md, "PARAMS", {"voltage": tmp_path})
    monkeypatch.setattr(results_md, "REPO", tmp_path.parent)
    monkeypatch.setattr(results_md, "RES", tmp_path / "none")
    m = {"pid": {"tuning_costs": {"1": 0.4, "2": 6.2}}}
    tuned = {"pid": json.loads((repo / "cosim" / "params" / "pid_gains.json").read_text())}
    rows = "\n".join(results_md.tuning_section("voltage", m, tuned))
    assert "| 330, 330 | yes, yes (outside the bounds) | 0.4, 6.2 |" in rows, rows
