"""Shared fixtures: the product FMUs built once per test session into a temp folder.

The build runs at the start of the session, before any test loads an FMU: pythonfmu FMUs
loaded into this process share its interpreter, and a build after them could pick up a
loaded FMU's temporary copy of pythonfmu (an FMU without binaries).
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def fmu_dir(tmp_path_factory):
    import fmu_build

    dest = tmp_path_factory.mktemp("fmus")
    assert fmu_build.main(["--dest", str(dest)]) == 0
    return dest
