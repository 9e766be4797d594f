"""The run's own costs (docs/benchmarks.md): the Integer outputs read on the adapters'
cached fast path give what the generic read gives, bit for bit, in a closed loop; the
recording's NPZ compression level, its files read by numpy.load and Recording.load."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from pythonfmu import Fmi2Slave

from cosim.results import recording as R
from cosim.results.recording import Recording


def _pair(torque: bool):
    from fmu_src.drs_blf_fmu import DrsBlfController
    from fmu_src.emla_plant_fmu import EmlaPlant

    c = DrsBlfController(instance_name="c", resources="")
    p = EmlaPlant(instance_name="p", resources="")
    vr_c = {v.name: k for k, v in c.vars.items()}
    vr_p = {v.name: k for k, v in p.vars.items()}
    # tight bounds and a fast reference: constraint events; the torque interface at a
    # heavy load: the drive's voltage limit
    c.set_real([vr_c["rho_1"]], [0.0005])
    p.set_boolean([vr_p["torque_interface"]], [torque])
    for s in (c, p):
        s.setup_experiment(0.0)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
    return c, p, vr_c, vr_p


def _closed_loop(read_int, torque: bool, n: int = 1500):
    """``n`` steps of DRS-BLF and the plant wired as the Jacobi master wires them; the
    Integer outputs read each step by ``read_int(slave, vrs)``; returns (the Integer
    readings, the Real outputs read at the end)."""
    c, p, vr_c, vr_p = _pair(torque)
    c_in = [vr_c[n] for n in ("x_ref", "v_ref", "x", "v", "i_q", "i_d")]
    c_out = [vr_c[n] for n in (("tau_ref",) if torque else ("u_q", "u_d"))]
    p_in = [vr_p[n] for n in (("tau_ref",) if torque else ("u_q", "u_d"))] + [vr_p["F_L"]]
    p_out = [vr_p[n] for n in ("x", "v", "i_q", "i_d")]
    ints_c, ints_p = [vr_c["constraint_events"]], [vr_p["drive_limited"]]
    h, got = 1e-3, []
    for k in range(n):
        t = k * h
        x_ref = 0.045 + 0.1 * min(t, 0.5)
        y_c, y_p = c.get_real(c_out), p.get_real(p_out)
        c.set_real(c_in, [x_ref, 0.1 if t < 0.5 else 0.0, *y_p])
        p.set_real(p_in, [*y_c, 25000.0 if t > 0.7 else 0.0])
        assert c.do_step(t, h) and p.do_step(t, h)
        got.append((*read_int(c, ints_c), *read_int(p, ints_p)))
    return got, c.get_real(c_out) + p.get_real(p_out)


def _generic(slave, vrs):
    """fmi2GetInteger without the fast path: the adapters' checked read of pythonfmu's."""
    return slave._typed_get(
        "fmi2GetInteger", "Integer", vrs, lambda v: Fmi2Slave.get_integer(slave, v)
    )


@pytest.mark.parametrize("torque", [False, True], ids=["voltage", "torque"])
def test_integer_fast_path_reads_what_the_generic_read_reads(torque):
    fast, end_fast = _closed_loop(lambda s, vrs: s.get_integer(vrs), torque)
    generic, end_generic = _closed_loop(_generic, torque)
    assert fast == generic
    assert repr(end_fast) == repr(end_generic)
    assert all(type(v) is int for row in fast for v in row)
    assert fast[-1][0] > 0  # the constraint events counted: the values moved


def test_integer_fast_path_is_taken_and_bounded():
    c, p, vr_c, vr_p = _pair(False)
    for s, name in ((c, "constraint_events"), (p, "drive_limited")):
        s.do_step(0.0, 1e-3)
        assert s.get_integer([{v.name: k for k, v in s.vars.items()}[name]]) == [0]
        assert len(s._get_int_plans) == 1 and s._int_reader is not None
    # a Real or unknown value reference keeps the generic path (and its refusal)
    assert c.get_integer([vr_c["u_q"]]) == [0]
    assert c._get_int_plans[(vr_c["u_q"],)] is None


# --- the NPZ recording ------------------------------------------------------------------


def _recording(n=2000):
    t = np.arange(n) * 1e-3
    data = np.column_stack([t, np.sin(t), np.cos(3 * t) * 1e3, np.round(t * 7)])
    return Recording(
        ["time", "plant.x", "plant.i_q", "controller.constraint_events"], data, {"step_size": 1e-3}
    )


@pytest.mark.parametrize("fmt", ["npz", "npz64"])
def test_npz_at_the_chosen_level_loads_with_numpy_and_recording(tmp_path, fmt):
    rec = _recording()
    (path,) = rec.save(tmp_path / "run", (fmt,))
    with zipfile.ZipFile(path) as z:
        infos = z.infolist()
        assert {i.filename for i in infos} >= {"data.npy", "names.npy", "meta.npy"}
        # the default level, 0: stored, as numpy.savez writes them
        assert R.NPZ_COMPRESSION_LEVEL == 0
        assert all(i.compress_type == zipfile.ZIP_STORED for i in infos)
    with np.load(path, allow_pickle=False) as z:  # what other readers do
        assert [str(n) for n in z["names"]] == rec.names
        assert json.loads(str(z["meta"]))["npz_precision"] == (
            "float64" if fmt == "npz64" else "float32"
        )
        assert z["data"].dtype == (np.float64 if fmt == "npz64" else np.float32)
    back = Recording.load(path)
    assert back.names == rec.names
    if fmt == "npz64":
        assert back.data.tobytes() == rec.data.tobytes()
    else:
        assert back["time"].tobytes() == rec["time"].tobytes()
        assert (
            back.data[:, 1:].tobytes() == rec.data[:, 1:].astype(np.float32).astype(float).tobytes()
        )


def test_npz_level_changes_the_size_not_the_content(tmp_path, monkeypatch):
    rec = _recording()
    sizes, datas, methods = {}, {}, {}
    for level in (0, 1, 6, 9):
        (path,) = rec.save(tmp_path / f"run{level}", ("npz64",), npz_level=level)
        sizes[level] = path.stat().st_size
        datas[level] = Recording.load(path).data.tobytes()
        with zipfile.ZipFile(path) as z:
            methods[level] = {i.compress_type for i in z.infolist()}
        with np.load(path, allow_pickle=False) as z:
            assert z["data"].tobytes() == rec.data.tobytes()
    assert datas[0] == datas[1] == datas[6] == datas[9] == rec.data.tobytes()
    assert methods == {
        0: {zipfile.ZIP_STORED},
        1: {zipfile.ZIP_DEFLATED},
        6: {zipfile.ZIP_DEFLATED},
        9: {zipfile.ZIP_DEFLATED},
    }
    assert sizes[9] <= sizes[1] < sizes[0]
    # the module's default is what a save without npz_level takes
    monkeypatch.setattr(R, "NPZ_COMPRESSION_LEVEL", 1)
    (path,) = rec.save(tmp_path / "default", ("npz64",))
    assert path.stat().st_size == sizes[1]


@pytest.mark.parametrize("level", [-1, 10, 1.0, True, "1"])
def test_a_bad_npz_level_is_refused_by_name_before_any_file(tmp_path, level):
    """npz_level: an int 0-9; anything else is a CosimError naming it and its value, and
    no file (CSV or NPZ) is written."""
    from cosim.base.errors import CosimError

    rec = _recording(10)
    with pytest.raises(CosimError, match=rf"npz_level = {level!r}: not a zlib level"):
        rec.save(tmp_path / "run", ("csv", "npz"), npz_level=level)
    assert not list(tmp_path.glob("run*"))


def test_deflate_token_deflates_at_level_1_and_needs_an_npz(tmp_path):
    from cosim.base.errors import CosimError

    rec = _recording()
    (stored,) = rec.save(tmp_path / "stored", ("npz",))
    (deflated,) = rec.save(tmp_path / "deflated", ("npz", "deflate"))
    (level1,) = rec.save(tmp_path / "level1", ("npz",), npz_level=R.DEFLATE_LEVEL)
    with zipfile.ZipFile(deflated) as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_DEFLATED}
    assert deflated.stat().st_size == level1.stat().st_size < stored.stat().st_size
    assert Recording.load(deflated).data.tobytes() == Recording.load(stored).data.tobytes()
    # an explicit level wins over the token
    (at9,) = rec.save(tmp_path / "at9", ("npz", "deflate"), npz_level=9)
    assert at9.stat().st_size <= deflated.stat().st_size
    # deflate alone (no NPZ to deflate), and an unknown token: refused by name, no file
    with pytest.raises(CosimError, match="deflate is for an NPZ recording"):
        rec.save(tmp_path / "csv_only", ("csv", "deflate"))
    with pytest.raises(CosimError, match=r"unknown recording formats \['zip'\]"):
        rec.save(tmp_path / "zip", ("npz", "zip"))
    assert not list(tmp_path.glob("csv_only*")) and not list(tmp_path.glob("zip*"))


def test_formats_of_the_command_line_flags():
    assert R.formats_of() == ("npz",)
    assert R.formats_of(full_precision=True) == ("npz64",)
    assert R.formats_of(deflate=True, csv=True) == ("npz", "deflate", "csv")
    assert R.formats_of(full_precision=True, deflate=True) == ("npz64", "deflate")


@pytest.mark.slow
def test_run_stores_its_recordings_and_deflates_them_with_the_flag(fmu_dir, tmp_path):
    """``emla-cosim run``: stored NPZ members by default, deflated with --deflate, the
    same channels bit for bit either way."""
    from pathlib import Path

    from cosim import cli

    short = Path(__file__).resolve().parents[1] / "scenarios" / "short.toml"
    methods, data = {}, {}
    for flag in ((), ("--deflate",)):
        out = tmp_path / ("deflated" if flag else "stored")
        argv = ["run", str(short), "--controller", "pid", "--fmu-dir", str(fmu_dir)]
        assert cli.main([*argv, "--out", str(out), "--no-plots", "-q", *flag]) == 0
        path = out / "short_pid.npz"
        with zipfile.ZipFile(path) as z:
            methods[flag] = {i.compress_type for i in z.infolist()}
        data[flag] = (Recording.load(path).data.tobytes(), path.stat().st_size)
    assert methods == {(): {zipfile.ZIP_STORED}, ("--deflate",): {zipfile.ZIP_DEFLATED}}
    assert data[()][0] == data[("--deflate",)][0]
    assert data[("--deflate",)][1] < 0.8 * data[()][1]
