"""Which form of the plant's typed step runs: compiled or ``plant_model/fast.py`` itself.

The plant's step (``RigidStep``, ``VoltageStep``, ``DriveStep``, the noise generator and
the sensors) is written once, in ``plant_model/fast.py``, and the build compiles that file
with Cython into ``plant_model._fast_compiled`` (``fmu_build.compiled``; in the plant
FMU's ``resources/plant_model/``).  :func:`step_module` is the guarded import every
:class:`~plant_model.plant.EmlaPlant` takes its step module from: the compiled module when
it imports and carries the hash of the ``fast.py`` beside it, otherwise ``fast.py``
interpreted (the same numbers to the last bit, more slowly); ``$EMLA_COSIM_STEP``
(:data:`STEP_ENV`, one of :data:`STEP_CHOICES`) can force either
(``emla_spec.compiled_forms``).  Standard library only: it runs inside the FMUs.
"""

from __future__ import annotations

from types import ModuleType

from emla_spec.compiled_forms import CHOICES, choose, file_sha256

from . import fast

#: "interpreted" runs plant_model/fast.py as Python even where its compiled form is there;
#: "compiled" makes a missing compiled form an error; unset or "auto": compiled if there
STEP_ENV = "EMLA_COSIM_STEP"
STEP_CHOICES = CHOICES


#: the hash of the fast.py this module runs, taken when it is imported: in a host that
#: ran another FMU first, plant_model may have come from that FMU's resources folder,
#: which the host can delete before this plant builds its step
_SOURCE_SHA256 = file_sha256(fast.__file__)


def _source_sha256() -> str | None:
    return _SOURCE_SHA256


def _import_compiled() -> ModuleType:
    # the guarded import: built by fmu_build.compiled, may be missing (no module to check)
    from . import _fast_compiled  # type: ignore[attr-defined]

    module: ModuleType = _fast_compiled
    return module


def step_module() -> tuple[ModuleType, str]:
    """(module, kind): the module whose ``RigidStep``, ``DriveStep``, ``Normals``,
    ``make_inline_rhs`` and ``make_flux`` the plants use, and what it is, "compiled" or
    "interpreted (why)".

    ``plant_model._fast_compiled`` is ``plant_model/fast.py`` compiled by the build
    (``fmu_build.compiled``; in an FMU's ``resources/plant_model/``).  It is used when it
    imports, and when it was compiled from this ``fast.py`` (the hash it carries);
    otherwise ``fast.py`` runs interpreted: the same numbers, to the last bit, more
    slowly.  Any ImportError (no such file, another Python, a missing library) falls back.
    ``$EMLA_COSIM_STEP`` (``STEP_CHOICES``) can force either (``emla_spec.compiled_forms``).
    """
    return choose(fast, _import_compiled, _source_sha256(), STEP_ENV, "step", "plant_model/fast.py")
