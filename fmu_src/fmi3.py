"""The FMI 3.0 front of the adapters: the same slave classes, their variable tables and
cores, behind pythonfmu3's FMI 3.0 binary.

An FMI 3.0 FMU of the project runs the class of its FMI 2.0 FMU (``fmu_src/*_fmu.py``,
unchanged: its lifecycle, variable access, FMU state, start values and core) with
:class:`Fmi3Front` in front of it.  The build writes a short slave script per FMU
(``fmu_build.builder3``) whose class is::

    class DrsBlfController(Fmi3Front, Fmi2Form, Fmi3Slave):
        TABLE = Fmi3Front.table_of(Fmi2Form)

with ``Fmi2Form`` the FMI 2.0 class (``fmu_src.drs_blf_fmu.DrsBlfController``) and
``Fmi3Slave`` pythonfmu3's.

What the front does:

* the FMI 3.0 calls pythonfmu3's binary makes (``get_float64``, ``set_int32``, ...) go to
  the FMI 2.0 methods of the class (``get_real``, ``set_integer``, ...), with the same
  value references: the table's variables keep the references of the FMI 2.0 FMU, and
  FMI 3.0's mandatory independent variable ``time`` comes after them
  (:data:`TIME`, read from the internal step counter);
* log messages: pythonfmu3's message record (it has a ``debug`` flag), the FMI 2.0 call
  names of the adapters' messages given as the FMI 3.0 calls, and no ``%`` escaping
  (FMI 3.0's logger takes the message as text, not as a format);
* ``to_xml``: the model description pythonfmu3's builder writes, from the registered
  variables (names, FMI 3.0 types, value references, start values read from the
  instance); the build completes it from the table (``fmu_build.model_description3``);
* a call of a type the FMUs do not have (Int64, UInt64; pythonfmu3's binary implements
  no Float32, Int8 .. UInt32) is refused with a message and, with the project's binary,
  fmi3Error (never an exception that pythonfmu3's binary makes fmi3Fatal).

The FMI 2.0 base classes stay pythonfmu's (``pythonfmu.Fmi2Slave``, pure Python, bundled
into the FMU's resources/pythonfmu/ as in the FMI 2.0 FMUs): one declaration, two
standards, and the FMI 2.0 FMUs are the bytes they were (this file is not in them).

Bundled into the FMI 3.0 FMUs only; pythonfmu3 is imported when a message is logged or
the model description is written.
"""

from __future__ import annotations

import re
from typing import Any

from fmu_src.vartable import Var

__all__ = ["FMI3_CALLS", "TIME", "TIME_NAME", "Fmi3Front", "fmi3_message"]

#: FMI 3.0's independent variable (every FMI 3.0 FMU has exactly one)
TIME_NAME = "time"
#: how the table carries it: a computed Real after the table's own variables (the
#: build writes it as causality="independent", without start and initial)
TIME = Var(
    TIME_NAME,
    "local",
    "continuous",
    unit="s",
    description="Simulation time (the independent variable): startTime + n * h, n the "
    "internal steps taken",
)

#: FMI 2.0 call names in the adapters' messages -> the FMI 3.0 call a host made
FMI3_CALLS = {
    "fmi2GetReal": "fmi3GetFloat64",
    "fmi2SetReal": "fmi3SetFloat64",
    "fmi2GetInteger": "fmi3GetInt32",
    "fmi2SetInteger": "fmi3SetInt32",
    "fmi2Instantiate": "fmi3InstantiateCoSimulation",
    "fmi2SetupExperiment": "fmi3EnterInitializationMode",
}
_CALL_RE = re.compile(r"\bfmi2([A-Z]\w*)")
#: FMI 2.0 type name (pythonfmu's variable classes) -> FMI 3.0 element
FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}


def fmi3_message(msg: str) -> str:
    """An adapter's message as an FMI 3.0 host reads it: the FMI 2.0 calls it names given
    as the FMI 3.0 ones, the ``%%`` of ``fmi_log`` (FMI 2.0's format string) undone."""
    msg = _CALL_RE.sub(lambda m: FMI3_CALLS.get(m.group(0), "fmi3" + m.group(1)), msg)
    return msg.replace("%%", "%")


class Fmi3Front:
    """Placed first in the bases of an FMI 3.0 slave class (see the module docstring)."""

    # what the FMI 2.0 class behind it provides (CoreSlave and pythonfmu's Fmi2Slave)
    vars: dict[int, Any]
    log_queue: list
    TABLE: tuple[Var, ...]

    @staticmethod
    def table_of(fmi2_class) -> tuple[Var, ...]:
        """The FMI 2.0 class's table with :data:`TIME` after its variables."""
        table = tuple(fmi2_class.TABLE)
        if any(v.name == TIME_NAME for v in table):
            raise ValueError(
                f"{fmi2_class.__name__} has a variable {TIME_NAME!r}: FMI 3.0's "
                "independent variable needs that name"
            )
        return (*table, TIME)

    def _output_getters(self) -> dict:
        getters = super()._output_getters()  # type: ignore[misc]
        getters[TIME_NAME] = self._time  # type: ignore[attr-defined]
        return getters

    # --- FMI 3.0 calls -> the FMI 2.0 methods ------------------------------------
    def get_float64(self, vrs):
        return self.get_real(vrs)  # type: ignore[attr-defined]

    def set_float64(self, vrs, values):
        return self.set_real(vrs, values)  # type: ignore[attr-defined]

    def get_int32(self, vrs):
        return self.get_integer(vrs)  # type: ignore[attr-defined]

    def set_int32(self, vrs, values):
        return self.set_integer(vrs, values)  # type: ignore[attr-defined]

    def _no_such_type(self, call: str, vrs) -> None:
        from fmu_src.registration import fmi_log

        fmi_log(
            self,
            f"{self.instance_name}: {call}(valueReferences={list(vrs)!r}): "  # type: ignore[attr-defined]
            "this FMU has no variable of that type; nothing done",
            3,
        )
        self._refuse()  # type: ignore[attr-defined]  # fmi3Error where the binary can say so

    def get_int64(self, vrs):
        self._no_such_type("fmi3GetInt64", vrs)
        return [0] * len(vrs)

    def set_int64(self, vrs, values):
        self._no_such_type("fmi3SetInt64", vrs)

    def get_uint64(self, vrs):
        import ctypes

        self._no_such_type("fmi3GetUInt64", vrs)
        return [ctypes.c_uint64(0)] * len(vrs)

    def set_uint64(self, vrs, values):
        self._no_such_type("fmi3SetUInt64", vrs)

    # --- messages -----------------------------------------------------------------
    def log(self, msg: str, status=0, category: str | None = None, debug: bool = False):
        from pythonfmu3.enums import Fmi3Status
        from pythonfmu3.fmi3slave import Fmi3SlaveBase
        from pythonfmu3.logmsg import LogMsg

        status = Fmi3Status(int(status))
        if category is None:
            category = f"logStatus{status.name.capitalize()}"
            if category not in Fmi3SlaveBase.log_categories:
                category = "logAll"
        self.log_queue.append(LogMsg(status, category, fmi3_message(str(msg)), bool(debug)))

    # --- the model description pythonfmu3's builder writes ---------------------------
    def to_xml(self, model_options=None):
        """fmiModelDescription with the registered variables (FMI 3.0 types, value
        references, causality, variability, the instance's start values); the build
        writes the rest from the table (``fmu_build.model_description3``)."""
        from xml.etree.ElementTree import Element, SubElement

        from pythonfmu3 import __version__
        from pythonfmu3.fmi3slave import Fmi3SlaveBase

        cls = type(self)
        attrib = {
            "fmiVersion": "3.0",
            "modelName": cls.__name__,
            "instantiationToken": "",
            "description": str(getattr(cls, "description", "") or ""),
            "author": str(getattr(cls, "author", "") or ""),
            "version": str(getattr(cls, "version", "") or ""),
            "generationTool": f"PythonFMU3 {__version__}",
        }
        root = Element("fmiModelDescription", attrib)
        SubElement(root, "CoSimulation", {"modelIdentifier": cls.__name__})
        cats = SubElement(root, "LogCategories")
        for name, text in Fmi3SlaveBase.log_categories.items():
            SubElement(cats, "Category", {"name": name, "description": text})
        mv = SubElement(root, "ModelVariables")
        for vr, var in self.vars.items():
            kind = type(var).__name__
            attrs = {
                "name": var.name,
                "valueReference": str(vr),
                "causality": var.causality.name if var.causality is not None else "local",
                "variability": (
                    var.variability.name if var.variability is not None else "continuous"
                ),
            }
            elem = SubElement(mv, FMI3_TYPES[kind], attrs)
            if var.name != TIME_NAME and var.getter is not None and var.start is not None:
                value = var.getter()  # the instance's value: checked against the table
                if kind == "String":
                    SubElement(elem, "Start", {"value": str(value)})
                elif kind == "Boolean":
                    elem.set("start", "true" if value else "false")
                else:
                    elem.set("start", repr(float(value)) if kind == "Real" else str(int(value)))
        SubElement(root, "ModelStructure")
        return root
