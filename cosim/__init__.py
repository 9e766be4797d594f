"""Co-simulation master, scenarios, metrics and tools around the EMLA FMUs.

The package is cut into wings by concern, each a sub-package that imports only the wings
below it (``tests/test_layers.py`` holds it so; docs/architecture.md draws it):

    base        errors, archive and path rules, file output, checked values, units, progress
    results     recording, metrics, plots, the results page
    system      the closed loop as data: components, connections, schedules, loops
    engine      FMI instances, the master and its compiled loop, isolation, the direct loop
    ssp         SSP export, start values, SSP reader
    design      linearised laws, stability limits, design gains, search boxes
    experiment  scenarios, gain files, runs through the master, user FMUs, ``check``
    tuning      optimisers, stop rule, objective, executor, ``tune()``
    studies     the seed study, the robustness campaign

and on top the command line (``cli`` parses, ``commands`` does).
"""


def version() -> str:
    """The installed distribution's version (pyproject's ``version``; ``emla-cosim
    --version``, ``emla_cosim.__version__``; the changelog's headings and the release tags
    ``v<version>`` follow it)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("emla-cosim")
    except PackageNotFoundError:  # a source tree that was never installed
        return "0+unknown"
