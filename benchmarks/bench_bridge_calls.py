"""Machine instructions per FMI call and per step of the checked lag pair, per FMU binary.

Two pythonfmu FMUs (first-order lags, tests/fixtures/lag_fmu.py) exchanging two reals
through the project's master make six FMI calls per step (two fmi2SetReal, two
fmi2DoStep, two fmi2GetReal).  Each of their doSteps checks its contract (the
communication point, every input and parameter finite), most of what a step costs: this
pair is no FMI ceiling; bench_cosim.py's minimal pythonfmu pair and C pair are.  The
script builds the pair once with each binary (``fmu_build.bridge``: the patched one and
pythonfmu's stock one), runs it for two step counts under ``valgrind --tool=callgrind``
and reports the difference per step (start-up excluded) and per call, plus the wall time
per step of the same runs without valgrind (best of ``--repeat``).  Instruction counts do
not depend on how busy the shared machine is; the wall times do.

    python benchmarks/bench_bridge_calls.py [--steps 1000 3000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

RUN = textwrap.dedent(
    """
    import sys, time
    from cosim.engine.master import Master
    from cosim.system.description import Component, Connection, SystemDescription
    lag, n, repeat = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    sysd = SystemDescription(
        [Component("a", lag, {"T": 0.01}), Component("b", lag, {"T": 0.02})],
        [Connection.parse("a.y -> b.u"), Connection.parse("b.y -> a.u")])
    best = float("inf")
    with Master(sysd) as m:
        for _ in range(repeat):
            t0 = time.perf_counter()
            rec = m.run(n * 0.001)
            best = min(best, time.perf_counter() - t0)
    print(len(rec), repr(float(rec["b.y"][-1])), best)
    """
)


def callgrind_total(lag: Path, n: int, tmp: Path) -> int:
    out = tmp / f"cg.{lag.parent.name}.{n}"
    env = dict(os.environ, PYTHONHASHSEED="0")
    r = subprocess.run(
        [
            "valgrind",
            "--tool=callgrind",
            f"--callgrind-out-file={out}",
            sys.executable,
            "-c",
            RUN,
            str(lag),
            str(n),
            "1",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=1800,
    )
    if r.returncode != 0:
        raise SystemExit(f"valgrind run failed:\n{r.stderr[-2000:]}")
    m = re.search(r"^summary: (\d+)", out.read_text(), re.MULTILINE)
    if m is None:
        m = re.search(r"^totals: (\d+)", out.read_text(), re.MULTILINE)
    return int(m.group(1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, nargs=2, default=(1000, 3000))
    ap.add_argument("--repeat", type=int, default=3, help="wall-time rounds (best taken)")
    ap.add_argument("--wall-steps", type=int, default=100_000)
    args = ap.parse_args(argv)
    import fmu_build

    n1, n2 = args.steps
    if not 0 < n1 < n2:
        ap.error("--steps: two step counts, the first smaller")
    have_valgrind = shutil.which("valgrind") is not None
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for bridge in ("stock", "patched"):
            lag = fmu_build.build_fmu(
                REPO / "tests" / "fixtures" / "lag_fmu.py", tmp / bridge, bridge=bridge
            )
            if fmu_build.bridge.bridge_of(lag) != bridge:
                raise SystemExit(f"the {bridge} FMU binary cannot be built here")
            r = subprocess.run(
                [sys.executable, "-c", RUN, str(lag), str(args.wall_steps), str(args.repeat)],
                capture_output=True,
                text=True,
                timeout=1800,
            )
            if r.returncode != 0:
                raise SystemExit(r.stderr[-2000:])
            n_rec, last, wall = r.stdout.split()
            per_step = None
            if have_valgrind:
                per_step = (callgrind_total(lag, n2, tmp) - callgrind_total(lag, n1, tmp)) / (
                    n2 - n1
                )
            results[bridge] = (float(wall) / args.wall_steps, per_step, last)
    for bridge, (wall, per_step, last) in results.items():
        ins = (
            f"{per_step / 1e3:6.1f} k instructions per step, {per_step / 6e3:5.1f} k per FMI call"
            if per_step is not None
            else "no valgrind: no instruction count"
        )
        print(
            f"{bridge:8s} checked lag pair: {ins}; {wall * 1e6:5.2f} us per step wall "
            f"(best of {args.repeat} x {args.wall_steps} steps); last b.y = {last}"
        )
    (sw, si, s_last), (pw, pi, p_last) = results["stock"], results["patched"]
    if si is not None:
        print(
            f"patched / stock: {pi / si:.2f} of the instructions per step "
            f"({si / pi:.2f}x fewer), wall {sw / pw:.2f}x faster"
        )
    print(f"same result with both binaries: {s_last == p_last}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
