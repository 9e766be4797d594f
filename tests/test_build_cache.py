"""The build cache is verified on reuse (fmu_build.scratch): each cached binary's size and
SHA-256 are recorded in the build.json beside it when it is built, checked before it is
reused (a mismatch is said and the binary rebuilt) and again on the bytes an FMU is
packaged with, so that a truncated or altered binary is never loaded or shipped."""

from __future__ import annotations

import json
import shutil

import pytest

from fmu_build import bridge, compiled
from fmu_build.scratch import (
    RECORD,
    CacheMismatch,
    artefact_record,
    cache_mismatch,
    read_verified,
    reusable,
)
from fmu_build.specs import FmuBuildError


def _entry(tmp_path, data: bytes = b"\x7fELF" + bytes(range(256)) * 8):
    folder = tmp_path / "0123456789abcdef"
    folder.mkdir()
    lib = folder / "_x_compiled.abi3.so"
    lib.write_bytes(data)
    (folder / RECORD).write_text(json.dumps({"artefact": artefact_record(lib)}))
    return folder, lib


def test_a_cached_binary_is_checked_against_its_size_and_hash(tmp_path):
    folder, lib = _entry(tmp_path)
    assert cache_mismatch(lib) is None
    assert read_verified(lib) == lib.read_bytes()
    data = lib.read_bytes()
    lib.write_bytes(data[:100])  # truncated
    assert cache_mismatch(lib) == f"100 bytes, built as {len(data)}"
    lib.write_bytes(data[:-64] + bytes(64))  # flipped bytes, same size
    assert cache_mismatch(lib).startswith("SHA-256 ")
    with pytest.raises(CacheMismatch, match=f"the cached binary {lib} is not the one built"):
        read_verified(lib)
    (folder / RECORD).write_text("{}")  # a cache of an earlier version: no record
    assert (
        cache_mismatch(lib)
        == f"its build record {folder / RECORD} has no size and SHA-256 of {lib.name}"
    )


def test_a_mismatching_entry_is_said_and_removed(tmp_path, capsys):
    folder, lib = _entry(tmp_path)
    assert reusable(folder, lib)
    size = lib.stat().st_size
    lib.write_bytes(lib.read_bytes()[:10])
    assert not reusable(folder, lib)
    assert not folder.exists()
    assert list(tmp_path.iterdir()) == []  # nothing left aside
    assert capsys.readouterr().err == (
        f"build_fmu: the cached {lib} is not the one built (10 bytes, built as {size}): "
        "rebuilding it\n"
    )


@pytest.fixture(scope="module")
def law_entry():
    """The compiled DRS-BLF law's cache entry (built now if it is not cached)."""
    _, missing = compiled.compiler()
    if missing:
        pytest.skip(f"the compiled law cannot be built here: {missing}")
    return compiled.build_compiled("emla_controller_fmu", "drs_blf_law", "_drs_blf_law_compiled")


def test_a_truncated_compiled_module_is_rebuilt_not_reused(law_entry, tmp_path, capsys):
    record = json.loads((law_entry.parent / RECORD).read_text())
    assert record["artefact"] == artefact_record(law_entry)
    cache = tmp_path / "cache"
    shutil.copytree(law_entry.parent, cache / law_entry.parent.name)
    copy = cache / law_entry.parent.name / law_entry.name
    copy.write_bytes(copy.read_bytes()[:4096])
    got = compiled.build_compiled(
        "emla_controller_fmu", "drs_blf_law", "_drs_blf_law_compiled", cache=cache
    )
    assert got == copy
    assert got.read_bytes() == law_entry.read_bytes()  # rebuilt: the same bytes
    assert cache_mismatch(got) is None
    assert f"build_fmu: the cached {copy} is not the one built (4096 bytes, built as" in (
        capsys.readouterr().err
    )


def test_only_verified_modules_are_packaged(law_entry, tmp_path, monkeypatch):
    folder = tmp_path / law_entry.parent.name
    shutil.copytree(law_entry.parent, folder)
    copy = folder / law_entry.name
    copy.write_bytes(copy.read_bytes()[:-8] + b"\xff" * 8)
    monkeypatch.setattr(compiled, "compiled_module", lambda package: copy)
    with pytest.raises(FmuBuildError, match=f"the cached binary {copy} is not the one built"):
        compiled.fmu_resources(["emla_controller_fmu"])


def test_a_truncated_bridge_binary_is_rebuilt_not_reused(tmp_path, monkeypatch, capsys):
    """The cached patched bridge is checked before it is reused (the rebuild is stopped at
    its first step here: the sdist), and a patched binary is packaged only as built."""
    tools, missing = bridge.toolchain()
    if missing:
        pytest.skip(f"the patched bridge cannot be built here: {missing}")
    key = bridge._inputs_key(tools, bridge.SOURCE)
    folder = tmp_path / key
    folder.mkdir()
    lib = folder / bridge.LIBRARY
    lib.write_bytes(b"\x7fELF" + bytes(5000))
    (folder / RECORD).write_text(json.dumps({"artefact": artefact_record(lib)}))
    assert bridge.build_patched(cache=tmp_path) == lib  # as built: reused
    assert bridge.Bridge("patched", lib).read() == lib.read_bytes()
    lib.write_bytes(lib.read_bytes()[:1000])
    with pytest.raises(FmuBuildError, match=f"the cached binary {lib} is not the one built"):
        bridge.Bridge("patched", lib).read()

    def no_sdist(cache=None):
        raise bridge.SourceUnavailable("stopped here")

    monkeypatch.setattr(bridge, "fetch_sdist", no_sdist)
    with pytest.raises(bridge.SourceUnavailable):
        bridge.build_patched(cache=tmp_path)
    assert not folder.exists()
    assert capsys.readouterr().err == (
        f"build_fmu: the cached {lib} is not the one built (1000 bytes, built as 5004): "
        "rebuilding it\n"
    )
