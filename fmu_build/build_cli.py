"""``python build_fmu.py`` / ``emla-cosim build``: build the FMUs, optionally regenerate
the cross-check artifacts.

The cross-check inputs come from a closed loop, which is the master's (``cosim``): the
caller passes the tree writer,
``main(argv, cross_check=cosim.engine.cross_check_loop.write_cross_check)``
(``build_fmu.py`` and ``emla-cosim build`` do), so that this package imports nothing of
``cosim``."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from .bridge import BRIDGE_ENV, BRIDGES, bridge_binary
from .builder import build_spec
from .cross_check_tree import CROSS_CHECK_DIR
from .specs import REPO, FmuBuildError, all_specs, product_specs

#: writes the cross-check tree of the FMUs in a folder: (fmu_dir, out_dir) -> model folders
CrossCheckWriter = Callable[[Path, Path], Sequence[Path]]

DESCRIPTION = (
    "Build the project's FMI 2.0 co-simulation FMUs with pythonfmu, fix up their "
    "modelDescription.xml and validate them with fmpy."
)


def main(argv: Sequence[str] | None = None, cross_check: CrossCheckWriter | None = None) -> int:
    """Build the FMUs (each once) and, with ``--cross-check``, write the cross-check tree
    with *cross_check* from the FMUs just built.  Returns the exit status."""
    parser = argparse.ArgumentParser(description=DESCRIPTION)
    parser.add_argument("--dest", default=str(REPO / "build" / "fmus"), help="output directory")
    parser.add_argument(
        "--cross-check",
        action="store_true",
        help="after building, regenerate the FMI cross-check artifacts (write_cross_check)",
    )
    parser.add_argument(
        "--cross-check-dir",
        "--out",
        dest="cross_check_dir",
        default=str(CROSS_CHECK_DIR),
        help="root of the cross-check tree (default: cross-check/ in the current folder)",
    )
    parser.add_argument(
        "--bridge",
        choices=BRIDGES,
        default=None,
        help="the FMU binary: 'patched' (pythonfmu's export library built from source with "
        f"this project's patches; the default, or ${BRIDGE_ENV}) or 'stock' (pythonfmu's "
        "prebuilt one); without a C++ compiler or CMake the build falls back to 'stock'",
    )
    parser.add_argument(
        "--fmi",
        default="2",
        metavar="VERSIONS",
        help="the FMI versions to build: 2 (the default), 3, or 2,3 (FMI 3.0 with "
        "pythonfmu3 into --dest3; docs/fmi3.md)",
    )
    parser.add_argument(
        "--dest3",
        default=None,
        help="output directory of the FMI 3.0 FMUs (default: build/fmus3)",
    )
    parser.add_argument(
        "names", nargs="*", help="FMU script stems to build (default: all product FMUs)"
    )
    args = parser.parse_args(argv)
    try:
        versions = fmi_versions(args.fmi)
    except ValueError as exc:
        parser.error(str(exc))
    specs = all_specs()
    stems = [s.name for s in specs]
    if len(set(stems)) != len(stems):
        raise FmuBuildError(f"FMU script names must be unique: {stems}")
    unknown = set(args.names) - set(stems)
    if unknown:
        parser.error(f"unknown FMU(s) {sorted(unknown)}; known: {stems}")
    if args.cross_check and args.names:
        parser.error("--cross-check builds every product FMU; do not name FMUs")
    if args.cross_check and cross_check is None:
        parser.error(
            "--cross-check needs the closed loop of the master: run it as "
            "'python build_fmu.py --cross-check' or 'emla-cosim build --cross-check'"
        )
    selected = [s for s in specs if s.name in args.names] if args.names else product_specs()
    if "3" in versions:
        products = {s.script for s in product_specs()}
        tests = [s.name for s in selected if s.script not in products]
        if tests:
            parser.error(f"--fmi 3 builds the product FMUs only, not {tests}")
    if args.cross_check and "2" not in versions:
        parser.error("--cross-check needs the FMI 2.0 FMUs (--fmi 2 or 2,3)")
    t_all = time.perf_counter()
    if "2" not in versions:
        return _build3(selected, args.dest3, t_all, args.bridge)
    try:
        bridge = bridge_binary(args.bridge)
    except FmuBuildError as exc:
        print(f"build_fmu: error: {exc}", file=sys.stderr)
        return 2
    print(f"FMU binary: {bridge.kind} ({bridge.path})")
    for spec in selected:
        t0 = time.perf_counter()
        try:
            fmu = build_spec(spec, args.dest, bridge.kind)
        except FmuBuildError as exc:
            print(f"build_fmu: error: {exc}", file=sys.stderr)
            return 2
        print(f"built {fmu} in {time.perf_counter() - t0:.2f} s")
    print(f"{len(selected)} FMU(s) in {time.perf_counter() - t_all:.2f} s")
    if "3" in versions:
        rc = _build3(selected, args.dest3, time.perf_counter(), args.bridge)
        if rc:
            return rc
    if args.cross_check:
        t0 = time.perf_counter()
        try:
            assert cross_check is not None  # parser.error above otherwise
            dirs = cross_check(Path(args.dest), Path(args.cross_check_dir))
        except FmuBuildError as exc:
            print(f"build_fmu: error: {exc}", file=sys.stderr)
            return 2
        for d in dirs:
            print(f"cross-check {d}")
        print(f"cross-check artifacts in {time.perf_counter() - t0:.2f} s")
    return 0


def fmi_versions(text: str) -> tuple[str, ...]:
    """The FMI versions of ``--fmi`` ("2", "3", "2,3" or "3,2"); ValueError naming a value
    that is none of them."""
    parts = [p.strip() for p in str(text).split(",")]
    bad = [p for p in parts if p not in ("2", "3")]
    if bad:
        raise ValueError(
            f"--fmi {text!r}: unknown FMI version {', '.join(repr(b) for b in bad)} "
            "(choose 2, 3 or 2,3)"
        )
    return tuple(sorted(set(parts)))


def _build3(selected, dest3, t_all: float, bridge: str | None) -> int:
    """The FMI 3.0 variants of *selected* into *dest3* (default build/fmus3)."""
    from .builder3 import FMI3_DEST, build_fmu3, fmi3_binary

    dest = Path(dest3) if dest3 else FMI3_DEST
    try:
        binary = fmi3_binary(bridge)
    except FmuBuildError as exc:
        print(f"build_fmu: error: {exc}", file=sys.stderr)
        return 2
    print(f"FMI 3.0 binary: {binary.kind} ({binary.path})")
    for spec in selected:
        t0 = time.perf_counter()
        try:
            fmu = build_fmu3(spec, dest, binary.read())
        except FmuBuildError as exc:
            print(f"build_fmu: error: {exc}", file=sys.stderr)
            return 2
        print(f"built {fmu} (FMI 3.0) in {time.perf_counter() - t0:.2f} s")
    print(f"{len(selected)} FMI 3.0 FMU(s) in {time.perf_counter() - t_all:.2f} s")
    return 0
