"""The archive guard (cosim.base.archive.open_archive) on archives of many entries.

    python benchmarks/bench_archive_guard.py [--entries 2000,8000,16000,24000]

Each archive holds ``modelDescription.xml`` and N small entries spread over folders
(``resources/d<i % 97>/f<i>.txt``), the shape of an FMU with a large resource tree.  The
guard checks every name (cosim.base.paths), the file/folder clash (a set of folder prefixes),
sizes and CRCs; it should grow linearly with N (before: quadratic, 16 k entries 75 s).
Prints seconds per archive and microseconds per entry.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import zipfile
from pathlib import Path

from cosim.base.archive import open_archive


def make(path: Path, n: int) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
        for i in range(n):
            zf.writestr(f"resources/d{i % 97}/f{i}.txt", b"x")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--entries", default="2000,8000,16000,24000")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.entries.split(",")):
            path = make(Path(tmp) / f"a{n}.fmu", n)
            t0 = time.perf_counter()
            with open_archive(path, required="modelDescription.xml"):
                pass
            dt = time.perf_counter() - t0
            print(
                f"{n:>7} entries ({path.stat().st_size / 1e6:.1f} MB): guard {dt:.3f} s, "
                f"{1e6 * dt / n:.1f} us per entry"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
