"""Building the project's FMUs (``python build_fmu.py``, ``emla-cosim build``).

    specs               FmuSpec, product_specs() (live view FMUS) / TEST_FMUS, capability
                        flags, DefaultExperiment
    builder             build_fmu(): pythonfmu build + post-processing + validation
    builder3, bridge3   the FMI 3.0 variants: build_fmu3() with pythonfmu3, and its binary
                        from pythonfmu3's hashed sdist with the project's patches
    model_description   modelDescription.xml post-processing (units, ModelStructure, ...)
    validation          fmpy's validation and the project's own checks
    cross_check         the FMI cross-check artifacts (write_cross_check, from a
                        closed loop the caller supplies: cosim.engine.cross_check_loop)
    cli                 main(argv), the command line of build_fmu.py

Standard library only at import time (pythonfmu, fmpy and numpy are imported by the
functions that need them), so importing it is cheap.  The FMUs and controllers it builds
are listed in ``emla_spec.registry``.  See docs/fmi-build.md.
"""

from __future__ import annotations

from .build_cli import main
from .builder import MANIFEST, build_fmu, build_spec, check_replaceable, load_table, read_manifest
from .cross_check_tree import (
    CROSS_CHECK_CASES,
    CROSS_CHECK_DIR,
    CROSS_CHECK_PLATFORM,
    CROSS_CHECK_TOOL,
    XC_LOAD,
    XC_WAYPOINTS,
    CrossCheckCase,
    cross_check_model_dir,
    read_csv_columns,
    simulate_reference,
    write_cross_check,
    write_csv_exact,
)
from .model_description import postprocess_model_description, rewrite_model_description
from .specs import (
    ALWAYS_BUNDLED,
    DEFAULT_CAPABILITIES,
    DEFAULT_EXPERIMENT,
    FMUS,
    REPO,
    TEST_FMUS,
    FmuBuildError,
    FmuSpec,
    all_specs,
    product_specs,
)
from .validation import validate

__all__ = [
    "ALWAYS_BUNDLED",
    "MANIFEST",
    "check_replaceable",
    "read_manifest",
    "CROSS_CHECK_CASES",
    "CROSS_CHECK_DIR",
    "CROSS_CHECK_PLATFORM",
    "CROSS_CHECK_TOOL",
    "DEFAULT_CAPABILITIES",
    "DEFAULT_EXPERIMENT",
    "FMUS",
    "REPO",
    "TEST_FMUS",
    "XC_LOAD",
    "XC_WAYPOINTS",
    "CrossCheckCase",
    "FmuBuildError",
    "FmuSpec",
    "all_specs",
    "build_fmu",
    "build_spec",
    "cross_check_model_dir",
    "load_table",
    "main",
    "postprocess_model_description",
    "product_specs",
    "read_csv_columns",
    "rewrite_model_description",
    "simulate_reference",
    "validate",
    "write_cross_check",
    "write_csv_exact",
]
