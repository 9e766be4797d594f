"""The drive's current-loop gains and rate are bounded by their physics (a stated range,
as the plant's other parameters declare theirs), and its voltage limiter cannot overflow:
a huge gain limits the command to the inverter's voltage in its direction, never 0 V
(``kp_q = 1e300`` made the drive apply 0 V and the rod stand still)."""

from __future__ import annotations

import math
import re

import pytest

from plant_model import EmlaParameters, fast
from plant_model.parameters import KI_MAX, KP_MAX


@pytest.mark.parametrize(
    "name,value,bound",
    [
        ("kp_q", 1e300, KP_MAX),
        ("kp_d", 2e5, KP_MAX),
        ("ki_q", 1e300, KI_MAX),
        ("ki_d", 1e9, KI_MAX),
        ("f_current", 1e9, 1e5),
    ],
)
def test_drive_gains_and_rate_outside_their_range_are_refused(name, value, bound):
    with pytest.raises(
        ValueError,
        match="^" + re.escape(f"EMLA parameter {name}={value!r} must be <= {bound!r}") + "$",
    ):
        EmlaParameters(**{name: value})
    EmlaParameters(**{name: bound})  # the bound itself is accepted


def test_a_run_with_a_huge_drive_gain_is_refused_naming_it(fmu_dir, tmp_path):
    """The reproduction: the torque interface with kp_q = 1e300 ran with the rod standing
    still and exited 0; now the run stops with the parameter, its value and its bound."""
    import subprocess
    import sys
    from pathlib import Path

    scn = tmp_path / "big.toml"
    scn.write_text(
        'name = "big"\nduration = 0.05\ninterface = "torque"\ncontrollers = ["pid"]\n'
        '[trajectory]\nwaypoints = "0:0.05; 0.05:0.05"\n'
        "[plant]\ncurrent_gains_auto = false\nkp_q = 1e300\n"
    )
    r = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", str(scn), "--fmu-dir", str(fmu_dir),
         "--out", str(tmp_path / "o"), "-q", "--no-plots"],
        cwd=Path(__file__).resolve().parents[1],
        capture_output=True,
        text=True,
    )  # fmt: skip
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "kp_q" in r.stderr and "1e+300" in r.stderr and "100000.0" in r.stderr, r.stderr


@pytest.mark.parametrize("kp", [1e6, 1e160, 1e300, 1e307])  # 1e307: a command near 1e308
@pytest.mark.parametrize("module", ["interpreted", "compiled"])
def test_the_limiter_limits_a_huge_command_in_its_direction(kp, module, request):
    impl = fast if module == "interpreted" else request.getfixturevalue("compiled")
    P = EmlaParameters()
    loop = impl.CurrentLoop(P, (kp, 1.0, kp, 1.0))
    uq, ud, I_q, I_d, limited = loop.step(10.0, 0.0, -2.0, 0.0, 0.0, 0.0)  # e_q = 10, e_d = 2
    assert limited
    assert math.hypot(uq, ud) == pytest.approx(P.u_max, rel=1e-12)
    assert uq / ud == pytest.approx(5.0, rel=1e-12)  # the direction of (Kp e_q, Kp e_d)
    assert math.isfinite(I_q) and math.isfinite(I_d)


def test_the_limiter_gives_the_same_bits_below_the_overflow(compiled):
    """A command that saturates without overflowing: the same formula as before, compiled
    and interpreted alike."""
    P = EmlaParameters()
    args = (50.0, 3.0, -1.5, 0.2, 4.0, -0.5)
    for kp in (16.0, 1e3, 1e5):
        py = fast.CurrentLoop(P, (kp, 600.0, kp, 600.0)).step(*args)
        c = compiled.CurrentLoop(P, (kp, 600.0, kp, 600.0)).step(*args)
        assert py == c
        u = math.sqrt(py[0] ** 2 + py[1] ** 2)
        assert not py[4] or u == pytest.approx(P.u_max, rel=1e-15)
