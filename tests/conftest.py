"""Shared fixtures: the product FMUs built once per test session into a temp folder."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    import build_fmu

    dest = tmp_path_factory.mktemp("fmus")
    assert build_fmu.main(["--dest", str(dest)]) == 0
    return dest
