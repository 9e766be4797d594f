"""Build the project's FMI 2.0 co-simulation FMUs with pythonfmu, fix up their
modelDescription.xml and validate them with fmpy.

    python build_fmu.py [--dest build/fmus] [NAME ...]
    python build_fmu.py --cross-check [--cross-check-dir cross-check]

The entry point only: the work is done by the ``fmu_build`` package (the FMU list in
``emla_spec.registry``, the build in ``fmu_build.builder``, the modelDescription.xml
post-processing in ``fmu_build.model_description``, the cross-check artifacts in
``fmu_build.cross_check_tree``, their closed-loop inputs in ``cosim.engine.cross_check_loop``).  See
docs/fmi-build.md.
"""

from __future__ import annotations

import sys

from fmu_build import main


def write_cross_check(fmu_dir, out_dir):
    # the master (numpy, fmpy, the closed loop) is imported only for --cross-check: a plain
    # build does not need it
    from cosim.engine.cross_check_loop import write_cross_check as write

    return write(fmu_dir, out_dir)


if __name__ == "__main__":
    sys.exit(main(cross_check=write_cross_check))
