"""The master's recordings (CSV, float32 and float64 NPZ, long runs) and load schedules
evaluated on the whole grid before the loop; how it calls pythonfmu FMUs (the GIL)."""

from __future__ import annotations

import math
import zipfile

import numpy as np
import pytest
from helpers_master import REPO, _system

from cosim.base.errors import CosimError
from cosim.engine.master import Master
from cosim.experiment.scenario import load_scenario
from cosim.results.recording import Recording


def test_recording_files_round_trip(fmu_dir, tmp_path):
    scn = load_scenario(REPO / "scenarios" / "short.toml")
    with Master(scn.system(fmu_dir, "pid"), record_every=10) as m:
        rec = m.run(0.2, output=tmp_path / "r")
    assert len(rec) == 20
    a = Recording.load(tmp_path / "r.csv")
    b = Recording.load(tmp_path / "r.npz")
    np.testing.assert_array_equal(a.data, rec.data)  # CSV: full precision
    # NPZ (default): float32 channels, the time column exact
    as_float32 = rec.data.astype(np.float32).astype(float)
    assert not np.array_equal(as_float32, rec.data)
    np.testing.assert_array_equal(b.data[:, 1:], as_float32[:, 1:])
    np.testing.assert_array_equal(b["time"], rec["time"])
    assert b.data.dtype == np.float64 and b.meta["npz_precision"] == "float32"
    np.testing.assert_allclose(b.data, rec.data, rtol=6e-8, atol=0)
    assert (tmp_path / "r.csv").read_text().startswith('"time","trajectory.x_ref"')
    assert b.meta["step_size"] == 1e-3
    # npz64 (--full-precision): float64 as the run had it
    rec.save(tmp_path / "full", ("npz64",))
    full = Recording.load(tmp_path / "full.npz")
    np.testing.assert_array_equal(full.data, rec.data)
    assert full.meta["npz_precision"] == "float64"
    with pytest.raises(CosimError, match="npz .float32. or npz64 .float64., not both"):
        rec.save(tmp_path / "both", ("npz", "npz64"))


def test_float32_recording_of_a_long_run_keeps_time_exact(tmp_path):
    """330 s at 1 ms: float32 cannot hold t_k = k * 1 ms (24-bit mantissa); the NPZ keeps
    the time column in float64, every other channel within float32's 6e-8 relative."""
    n = 330_001
    t = np.arange(n) * 1e-3
    data = np.column_stack([t, 0.05 + 0.2 * np.sin(t), 87.0 * np.cos(t)])
    assert not np.array_equal(t.astype(np.float32).astype(float), t)
    rec = Recording(["time", "plant.x", "plant.i_q"], data)
    rec.save(tmp_path / "long", ("npz",))
    got = Recording.load(tmp_path / "long.npz")
    np.testing.assert_array_equal(got["time"], t)
    np.testing.assert_allclose(got.data[:, 1:], data[:, 1:], rtol=6e-8, atol=0)
    # stored (zlib level 0): float32 channels and a float64 time column against float64
    # rows, 20 bytes a row against 24, plus the members' headers
    size = (tmp_path / "long.npz").stat().st_size
    rec.save(tmp_path / "long64", ("npz64",))
    size64 = (tmp_path / "long64.npz").stat().st_size
    assert n * 20 < size < n * 20 + 4096
    assert n * 24 < size64 < n * 24 + 4096


@pytest.mark.parametrize(
    "schedule",
    [
        "0:0; 165:0; 166:25000; 330:25000",  # the paper's load
        "0.0005:-300; 0.0123:7.25; 0.02:1e4",  # odd times, before the first point, negative
        "0.3:42",  # one point: constant
    ],
)
def test_precomputed_load_values_equal_schedule_calls_to_the_bit(schedule):
    """The master evaluates every schedule on the whole grid before the loop
    (``cosim.system.schedules.on_grid``); the scenario loads do it with numpy (their
    ``on_grid``): the same floats as calling them at every t_k = k h."""
    from cosim.system.schedules import StepLoad, TableLoad, on_grid
    from plant_model.load import LoadProfile

    n, h = 40000, 1e-3
    table = TableLoad(LoadProfile(schedule).points)
    assert hasattr(table, "on_grid")
    for sched in (LoadProfile(schedule), table):  # plain: called per step; table: numpy
        got = on_grid(sched, n, h)
        assert len(got) == n
        assert list(got) == [sched(k * h) for k in range(n)]
    for other in (StepLoad(12.3456, 2.5e4, -1.0), lambda t: math.sin(t) * 1e3):
        assert list(on_grid(other, n, h)) == [other(k * h) for k in range(n)]


def test_a_schedules_own_grid_evaluation_is_checked():
    from cosim.system.schedules import on_grid

    class Short:
        def __call__(self, t):
            return 0.0

        def on_grid(self, n, h):
            return [0.0] * (n - 1)

    with pytest.raises(ValueError, match=r"on_grid\(10, 0\.001\) gave 9 values, not 10"):
        on_grid(Short(), 10, 1e-3)


def test_failing_or_non_numeric_schedule_is_refused_before_any_step(fmu_dir):
    """Schedules are evaluated before the loop: one that raises (or returns no number)
    stops the run before its first step, naming the injection and the time."""
    from cosim.system.description import SystemError_

    def boom(t):
        if t >= 0.0125:
            raise ZeroDivisionError("bad table")
        return 0.0

    for sched, what in (
        (boom, r"schedule\(t=0\.013\d*\) raised ZeroDivisionError"),
        (lambda t: None, r"schedule\(t=0\.0\) raised TypeError"),
    ):
        sysd = _system(fmu_dir)
        sysd.injections[0] = type(sysd.injections[0])("plant", "F_L", sched)
        with (
            Master(sysd) as m,
            pytest.raises(SystemError_, match="injection into plant.F_L: " + what),
        ):
            m.run(0.1)


def test_pythonfmu_fmus_are_called_holding_the_gil(fmu_dir, tmp_path):
    """A pythonfmu FMU (resources/slavemodule.txt) gets its hot-loop functions through
    ctypes.PyDLL; any other FMU through ctypes.CDLL (the GIL released for the call)."""
    import ctypes

    from cosim.engine.fmi import FmuComponent

    fc = FmuComponent("plant", fmu_dir / "EmlaPlant.fmu")
    assert fc.embeds_python
    fc.instantiate()
    try:
        assert fc.bare["fmi2DoStep"]._flags_ & ctypes._FUNCFLAG_PYTHONAPI
    finally:
        fc.close()
    plain = tmp_path / "NotPython.fmu"
    with zipfile.ZipFile(fmu_dir / "EmlaPlant.fmu") as src, zipfile.ZipFile(plain, "w") as dst:
        for item in src.infolist():
            if item.filename != "resources/slavemodule.txt":
                dst.writestr(item, src.read(item.filename))
    assert not FmuComponent("c", plain).embeds_python
