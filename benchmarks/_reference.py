"""Shared by the benchmark and study scripts: the test modules' Radau references."""

from __future__ import annotations

import importlib.util
from pathlib import Path


def test_module(name: str):
    """A module of tests/ (its Radau reference and profiles), imported from its file."""
    path = Path(__file__).resolve().parents[1] / "tests" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
