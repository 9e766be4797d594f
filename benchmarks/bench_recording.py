"""The NPZ recording's zlib level: time and file size of ``Recording.save`` per level.

Saves one recording (an NPZ file of ``emla-cosim run``, e.g. the paper scenario's
``results/paper_drs-blf.npz``; ``--full-precision`` ones too) at each level of ``--levels``,
as the run saves it (``cosim.results.recording.write_npz``), and prints per level the file
size and the time of a save: the best of ``--repeat`` rounds, the levels interleaved in
each round (the machine is shared: compare the ratios to the default level within the
run), and with ``--instructions`` callgrind's instructions of one save (a child that
loads the file and saves it once, against one that only loads it), also per recorded
step.  Each saved file is read back with ``numpy.load`` and ``Recording.load`` and must
give the same channels.

    python benchmarks/bench_recording.py RECORDING.npz [RECORDING.npz ...]
                                         [--levels 0,1,2,3,6,9] [--repeat 3]
                                         [--instructions]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import _callgrind  # benchmarks/_callgrind.py
import numpy as np

from cosim.results import recording as R
from cosim.results.recording import Recording

DEFAULT_LEVEL = 6  # numpy.savez_compressed's (zlib's default)


def _format_of(rec: Recording) -> str:
    return "npz64" if rec.meta.get("npz_precision") == "float64" else "npz"


def save_at(rec: Recording, stem: Path, level: int) -> Path:
    saved = R.NPZ_COMPRESSION_LEVEL
    R.NPZ_COMPRESSION_LEVEL = level
    try:
        (path,) = rec.save(stem, (_format_of(rec),))
    finally:
        R.NPZ_COMPRESSION_LEVEL = saved
    return path


def child(args) -> None:
    """Load ``args.files[0]``; save it ``--saves`` times at ``--level`` (callgrind)."""
    rec = Recording.load(Path(args.files[0]))
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.saves):
            save_at(rec, Path(tmp) / f"r{i}", args.level)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--levels", default="0,1,2,3,6,9")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--instructions", action="store_true")
    ap.add_argument("--saves", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--level", type=int, default=DEFAULT_LEVEL, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.saves is not None:
        return child(args)
    levels = [int(s) for s in args.levels.split(",")]
    if DEFAULT_LEVEL not in levels:
        levels.append(DEFAULT_LEVEL)
    print(f"the run's level: {R.NPZ_COMPRESSION_LEVEL} (cosim.results.recording)")
    for name in args.files:
        rec = Recording.load(Path(name))
        rows = len(rec)
        print(
            f"{name}: {rows} rows x {len(rec.names)} channels, {_format_of(rec)} "
            f"(as saved: {Path(name).stat().st_size / 1e6:.2f} MB)"
        )
        best: dict[int, float] = {}
        sizes: dict[int, int] = {}
        with tempfile.TemporaryDirectory() as tmp:
            for _ in range(args.repeat):
                for level in levels:
                    t0 = time.perf_counter()
                    path = save_at(rec, Path(tmp) / f"l{level}", level)
                    wall = time.perf_counter() - t0
                    best[level] = min(wall, best.get(level, wall))
                    sizes[level] = path.stat().st_size
            for level in levels:
                path = Path(tmp) / f"l{level}.npz"
                with np.load(path, allow_pickle=False) as z:
                    assert [str(n) for n in z["names"]] == rec.names
                back = Recording.load(path)
                assert back.data.tobytes() == rec.data.tobytes(), f"level {level} differs"
        ir: dict[int, float] = {}
        if args.instructions:
            why = _callgrind.available()
            if why:
                print(f"instructions: left out ({why})")
            else:
                argv = [Path(__file__).name, str(Path(name).resolve())]
                load_only = _callgrind.total_instructions([*argv, "--saves", "0"])
                for level in levels:
                    one = _callgrind.total_instructions(
                        [*argv, "--saves", "1", "--level", str(level)]
                    )
                    ir[level] = one - load_only
        b0, s0 = best[DEFAULT_LEVEL], sizes[DEFAULT_LEVEL]
        for level in levels:
            line = (
                f"  level {level}: {sizes[level] / 1e6:7.2f} MB ({sizes[level] / s0 - 1:+6.1%} "
                f"against {DEFAULT_LEVEL}), save {best[level]:6.2f} s "
                f"({best[level] / b0:4.2f}x level {DEFAULT_LEVEL}'s, best of {args.repeat})"
            )
            if level in ir:
                m, k = ir[level] / 1e6, ir[level] / rows / 1e3
                line += f", {m:8.1f} M instructions ({k:5.2f} k per row)"
            print(line, flush=True)


if __name__ == "__main__":
    sys.exit(main())
