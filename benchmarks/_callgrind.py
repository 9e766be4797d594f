"""Shared by the benchmark scripts: instructions per step by callgrind, two run lengths
differenced (the start-up, imports, FMU loading and initialization cancel out).

    per_step(["bench_cosim.py", "--child", ...], "--steps", 1000, 3000, env={...})

runs ``python <script> <args> --steps N`` under ``valgrind --tool=callgrind`` for both N
and returns (Ir(long) - Ir(short)) / (long - short).  valgrind: ``apt-get install
valgrind``.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def available() -> str | None:
    """None if callgrind can run here, else why not (one line)."""
    return None if shutil.which("valgrind") else "no valgrind (apt-get install valgrind)"


def total_instructions(argv: list[str], env: dict | None = None) -> int:
    """Instructions (Ir) of ``python argv...`` from start to exit under callgrind."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, *argv]
        # a fixed hash seed: dict and set layouts, hence the counts, repeat from run to run;
        # one OpenBLAS thread: numpy's idle BLAS threads spin, and callgrind counts every
        # thread's instructions, so with more the count follows the machine's load
        r = subprocess.run(
            cmd,
            cwd=HERE,
            capture_output=True,
            text=True,
            env={"PYTHONHASHSEED": "0", **os.environ, "OPENBLAS_NUM_THREADS": "1", **(env or {})},
        )
        if r.returncode != 0:
            tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-15:])
            raise RuntimeError(f"{' '.join(argv)} under callgrind failed:\n{tail}")
        m = re.search(r"^summary:\s*(\d+)", out.read_text(), re.M)
        if m is None:
            raise RuntimeError(f"no summary in {out}")
        return int(m.group(1))


def per_step(argv: list[str], option: str, short: int, long: int, env: dict | None = None) -> float:
    """Instructions per step: ``argv + [option, N]`` for N = short and long, differenced.

    The short run goes once first without callgrind, so that a module whose source is
    newer than its cached bytecode (a checkout, an edit) is compiled there: compiled in
    the first measured run only, it would be subtracted from the steps (one such edit of
    four modules took 9 k off a 50.8 k step)."""
    subprocess.run(
        [sys.executable, *argv, option, str(short)],
        cwd=HERE,
        capture_output=True,
        env={**os.environ, **(env or {})},
        check=True,
    )
    a = total_instructions([*argv, option, str(short)], env)
    b = total_instructions([*argv, option, str(long)], env)
    return (b - a) / (long - short)
