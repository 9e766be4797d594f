"""Shared fixtures and helpers.

* ``fmu_dir``: the product FMUs, built once per test session into a temp folder (with the
  build time of each in ``BUILD_TIMES``).  The build runs at the start of the session,
  before any test loads an FMU: pythonfmu FMUs loaded into this process share its
  interpreter, and a build after them could pick up a loaded FMU's temporary copy of
  pythonfmu (an FMU without binaries).
* ``unzipped``: those FMUs extracted, with their model descriptions.
* ``fmu_instance``: :class:`FmuInstance` factory, an fmpy FMU2Slave with name-based typed
  access and a capturing logger, of a product FMU or any extracted FMU.
* ``wheel``: the project's wheel, built once per session from the tracked files.
* ``native_tool``: a module of tools/native_host (ecos, libcosim runners), from its file.
* test FMUs built once per session: ``hydraulic`` (examples/hydraulic_load, in ``hyd_dir``),
  ``counter`` and ``hostile`` (C FMUs of tests/fixtures), ``lag_fmu`` (with ``lag_dir`` and
  ``lag_md``) and ``probe_fmu`` (pythonfmu FMUs); ``compiled``, the plant's compiled step
  (``with_compiled``: plants built in the test find it); ``fmus``, the product FMUs' folder.
* ``scenario`` and ``archive``: the SSP tests' scenario and its exported archive.
* shared helper code lives in the ``helpers_*.py`` modules of this folder.
* the ``slow`` marker (registered in pyproject.toml): ``python -m pytest -m "not slow"``
  is the quick local run.
"""

from __future__ import annotations

import importlib.util
import signal
import sys
import time
from pathlib import Path

import pytest

# Started in the background by a shell without job control (`cmd &` in a script), the
# suite inherits SIGINT ignored, passes that on to every process it starts, and the tests
# of Ctrl-C would send a signal nobody hears: the suite takes Python's own handling back.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

REPO = Path(__file__).resolve().parents[1]
H = 0.001
#: model -> seconds its build took in this session (filled by ``fmu_dir``)
BUILD_TIMES: dict[str, float] = {}
#: [True] when the session's FMUs carry pythonfmu's stock binary (``fmu_dir``)
_STOCK_SESSION: list = []


@pytest.fixture(scope="session", autouse=True)
def fmu_dir(tmp_path_factory):
    import fmu_build
    from fmu_build.bridge import bridge_of

    dest = tmp_path_factory.mktemp("fmus")
    for spec in fmu_build.FMUS:
        t0 = time.perf_counter()
        fmu = fmu_build.build_spec(spec, dest)
        BUILD_TIMES[fmu.stem] = time.perf_counter() - t0
    _STOCK_SESSION.append(bridge_of(fmu) == "stock")
    return dest


@pytest.fixture(scope="session")
def fmu_bridge(fmu_dir) -> str:
    """ "patched" or "stock": the binary the session's FMUs carry (fmu_build.bridge; the
    build falls back to pythonfmu's stock binary where no C++ compiler is found)."""
    from fmu_build.bridge import bridge_of

    return bridge_of(fmu_dir / "EmlaPlant.fmu")


@pytest.fixture(scope="session")
def build_times(fmu_dir) -> dict[str, float]:
    return dict(BUILD_TIMES)


@pytest.fixture(scope="session")
def unzipped(fmu_dir, tmp_path_factory) -> dict:
    """model -> (extraction folder, fmpy model description) of every product FMU."""
    from fmpy import extract, read_model_description

    from emla_spec.registry import MODELS

    out = {}
    for model in MODELS:
        fmu = fmu_dir / f"{model}.fmu"
        d = extract(str(fmu), unzipdir=str(tmp_path_factory.mktemp(f"{model}_unzipped")))
        out[model] = (d, read_model_description(str(fmu)))
    return out


class FmuInstance:
    """An fmpy FMU2Slave with name-based typed access and a capturing logger."""

    def __init__(self, unzip_dir, md, name, logging_on=True):
        from fmpy.fmi2 import (
            FMU2Slave,
            defaultCallbacks,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        self.messages: list[tuple[int, str, str]] = []

        def log(env, instance_name, status, category, message):
            self.messages.append((status, (category or b"").decode(), (message or b"").decode()))

        self._log_cb = fmi2CallbackLoggerTYPE(log)  # keep alive
        cb = fmi2CallbackFunctions()
        cb.logger = self._log_cb
        cb.allocateMemory = defaultCallbacks.allocateMemory
        cb.freeMemory = defaultCallbacks.freeMemory
        self.callbacks = cb
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=unzip_dir,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate(callbacks=cb, loggingOn=logging_on)

    def set(self, **values):
        for name, value in values.items():
            v = self.vars[name]
            vr = [v.valueReference]
            if v.type == "Real":
                self.fmu.setReal(vr, [float(value)])
            elif v.type == "Integer":
                self.fmu.setInteger(vr, [int(value)])
            elif v.type == "Boolean":
                self.fmu.setBoolean(vr, [bool(value)])
            else:
                self.fmu.setString(vr, [str(value)])

    def get(self, *names):
        out = []
        for name in names:
            v = self.vars[name]
            vr = [v.valueReference]
            if v.type == "Real":
                out.append(self.fmu.getReal(vr)[0])
            elif v.type == "Integer":
                out.append(self.fmu.getInteger(vr)[0])
            elif v.type == "Boolean":
                out.append(self.fmu.getBoolean(vr)[0])
            else:
                out.append(self.fmu.getString(vr)[0].decode())
        return out

    def outputs(self):
        return [v.name for v in self.md.modelVariables if v.causality == "output"]

    def init(self, start_time=0.0, **params):
        self.fmu.setupExperiment(startTime=start_time)
        self.set(**params)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        return self

    def step(self, t, h=H):
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def run(self, k0, n, output, **inputs):
        """Steps k0 .. k0+n-1 with *inputs* set before each; *output* after each."""
        values = []
        for k in range(k0, k0 + n):
            self.set(**inputs)
            self.step(k * H)
            values.append(self.get(output)[0])
        return values

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.fixture
def fmu_instance(unzipped):
    """``fmu_instance(model, name=None, logging_on=True)`` for a product FMU, or
    ``fmu_instance((unzip_dir, md), name, ...)`` for any extracted FMU."""

    def make(source, name=None, logging_on=True):
        if isinstance(source, str):
            unzip_dir, md = unzipped[source]
            name = name or source.lower()
        else:
            unzip_dir, md = source
            name = name or "inst"
        return FmuInstance(unzip_dir, md, name, logging_on=logging_on)

    return make


@pytest.fixture
def unimportable(monkeypatch):
    """``unimportable(package, name, why)``: ``from package import name`` fails with
    ``ImportError(why)`` for the rest of the test (a compiled form that cannot load here:
    another Python, a missing library); a module already imported under that name is
    forgotten first."""
    import builtins
    import sys

    real_import = builtins.__import__
    blocked = {}

    def guarded(name, globals=None, locals=None, fromlist=(), level=0):
        for wanted, why in blocked.items():
            if fromlist and wanted in fromlist:
                raise ImportError(why)
        return real_import(name, globals, locals, fromlist, level)

    def block(package, name, why):
        monkeypatch.delitem(sys.modules, f"{package}.{name}", raising=False)
        blocked[name] = why

    monkeypatch.setattr(builtins, "__import__", guarded)
    return block


@pytest.fixture(scope="session")
def wheel(tmp_path_factory) -> Path:
    """The project's wheel from the tracked files, as ``pip install .`` builds it."""
    from helpers_wheel import build_wheel, tracked_files

    files = tracked_files()
    if files is None:
        pytest.skip("not a git checkout: the tracked files are not known")
    return build_wheel(tmp_path_factory.mktemp("wheel"), files)


@pytest.fixture(scope="session")
def native_tool():
    """``native_tool("run_native")``: a module of tools/native_host, imported from its
    file (once; later calls return the same module)."""

    def load(name: str):
        if name in sys.modules:
            return sys.modules[name]
        path = REPO / "tools" / "native_host" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module

    return load


# --- the C test FMUs: the HydraulicLoad example, tests/fixtures/counter and hostile ----------


@pytest.fixture(scope="session")
def hyd_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("hydraulic")


@pytest.fixture(scope="session")
def hydraulic(hyd_dir):
    """The example FMU, compiled with gcc and validated with fmpy (build.build)."""
    from helpers_byo import BUILD

    return BUILD.build(hyd_dir)


@pytest.fixture(scope="session")
def counter(tmp_path_factory):
    """tests/fixtures/counter: a C FMU with Integer and Boolean ports."""
    from helpers_byo import c_fixture_fmu

    return c_fixture_fmu("counter", "Counter", tmp_path_factory.mktemp("counter"))


@pytest.fixture(scope="session")
def hostile(tmp_path_factory):
    """tests/fixtures/hostile: a C FMU that misbehaves in fmi2DoStep (its ``mode``)."""
    from helpers_byo import c_fixture_fmu

    return c_fixture_fmu("hostile", "Hostile", tmp_path_factory.mktemp("hostile"))


# --- the pythonfmu test FMUs: tests/fixtures/lag_fmu.py and the probe FMU -------------------
#: test FMU -> seconds its build took (filled by ``lag_fmu``; inspect with --pdb etc.)
TEST_FMU_BUILD_TIMES: dict[str, float] = {}


@pytest.fixture(scope="session")
def lag_fmu(tmp_path_factory) -> Path:
    from helpers_lag import LAG_SCRIPT

    import fmu_build

    dest = tmp_path_factory.mktemp("fmus")
    t0 = time.perf_counter()
    fmu = fmu_build.build_fmu(LAG_SCRIPT, dest)
    TEST_FMU_BUILD_TIMES["LagFmu"] = time.perf_counter() - t0
    return fmu


@pytest.fixture(scope="session")
def lag_dir(lag_fmu, tmp_path_factory) -> str:
    from fmpy import extract

    return extract(str(lag_fmu), unzipdir=str(tmp_path_factory.mktemp("lag_unzipped")))


@pytest.fixture(scope="session")
def lag_md(lag_fmu):
    from fmpy import read_model_description

    return read_model_description(str(lag_fmu))


@pytest.fixture(scope="session")
def probe_fmu(tmp_path_factory) -> Path:
    """A second FMU built from a script outside the repo that imports a bundled
    package (probe_pkg) and raises in do_step when u > 0.5 (helpers_lag.build_probe_fmu)."""
    from helpers_lag import build_probe_fmu

    src = tmp_path_factory.mktemp("probe_src")
    return build_probe_fmu(src, tmp_path_factory.mktemp("probe_fmu"))


@pytest.fixture(scope="module")
def fmus(fmu_dir) -> Path:
    """The session's product FMUs (conftest.fmu_dir)."""
    return fmu_dir


# --- the plant's compiled step (tests/test_compiled_step_*.py) ------------------------------
# (tests/test_compiled_law.py has fixtures of these names of its own: the compiled law)


def load_compiled_form(module: str, what: str):
    """The compiled module *module* (a dotted name of ``fmu_build.compiled.COMPILED``),
    loaded from the build's binary, not through its guarded import; skipped where it cannot
    be built, and a failure in CI, which must build *what* ("the compiled step")."""
    import os

    from fmu_build import compiled as build

    tools, missing = build.compiler()
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"CI must build {what}: {missing}")
        pytest.skip(f"{what} cannot be built here: {missing}")
    lib = build.compiled_module(module)
    spec = importlib.util.spec_from_file_location(module, lib)
    loaded = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(loaded)
    return loaded


@pytest.fixture(scope="session")
def compiled():
    """The compiled module, loaded from the build's binary (not through step_module)."""
    return load_compiled_form("plant_model._fast_compiled", "the compiled step")


@pytest.fixture
def with_compiled(compiled, monkeypatch):
    """Plants built in the test find the compiled step (``fmu_build.compiled.activate``)."""
    import plant_model.step_choice as plant_module

    monkeypatch.setitem(sys.modules, "plant_model._fast_compiled", compiled)
    monkeypatch.delenv(plant_module.STEP_ENV, raising=False)
    return compiled


# --- the SSP export tests (tests/test_ssp_*.py) ---------------------------------------------


@pytest.fixture(scope="module")
def scenario():
    """scenarios/short.toml cut to 4 s with a 5 cm move from 1 s to 3 s, the 25 kN load
    step at 2 s, and parameters of every FMU type set away from their defaults (Real,
    Integer, Boolean, String)."""
    import dataclasses

    from helpers_ssp import DURATION

    from cosim.experiment.scenario import load_scenario
    from cosim.system.schedules import StepLoad

    scn = load_scenario(REPO / "scenarios" / "short.toml")
    cparams = {c: dict(v) for c, v in scn.controller_parameters.items()}
    cparams["drs-blf"].update({"rho_1": 0.012})
    cparams["pid"].update({"Kp_x": 22000.0})
    return dataclasses.replace(
        scn,
        duration=DURATION,
        load=StepLoad(2.0, 25000.0),
        waypoints="0:0.05; 1:0.05; 3:0.1; 4:0.1",
        plant={**scn.plant, "seed": 3, "x_bits": 16, "quantize_x": True, "x_noise": 2e-6},
        controller_parameters=cparams,
    )


@pytest.fixture(scope="module")
def archive(fmu_dir, scenario, tmp_path_factory):
    from cosim.ssp.export import export_ssp

    return export_ssp(
        scenario, "drs-blf", fmu_dir, tmp_path_factory.mktemp("ssp") / "closed_loop.ssp"
    )


# --- the end of the test process --------------------------------------------------------
# pythonfmu 0.7.0's stock binary tears its interpreter state down at exit after exit() has
# destroyed it: with several of our FMUs used in one process the exit intermittently
# aborts with "corrupted double-linked list" (pythonfmu issues #228, #229; docs/fmus/
# README.md, "Several pythonfmu FMUs in one process").  The patched binary the build makes
# by default has no such teardown and the session exits normally.  Only where the session's
# FMUs carry the stock binary (no C++ compiler here) does it end without interpreter
# finalization, after pytest has reported everything, with pytest's exit status.
_EXIT_STATUS: list = []


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS.append(int(exitstatus))


def pytest_unconfigure(config):
    import logging
    import os

    if not _EXIT_STATUS or not any(_STOCK_SESSION):
        return
    from cosim.engine.fmi import remove_extractions
    from cosim.engine.lifecycle import _close_live_masters, fmu_libraries_loaded

    fmpy_loaded = "fmpy.fmi2" in sys.modules  # fmpy's own simulate_fmu loads libraries too
    if fmu_libraries_loaded() or fmpy_loaded:
        _close_live_masters()
        remove_extractions()
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[-1])
