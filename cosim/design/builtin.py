"""The designs of the product's controllers, registered under their keys when the design
wing is imported (``cosim.design.catalog``)."""

from __future__ import annotations

from cosim.design import drs_blf_i_design
from cosim.design.boxes import drs_blf_boxes, pid_boxes
from cosim.design.catalog import Design, register_design
from cosim.design.stability import drs_blf_design, drs_blf_law, pid_design, pid_law

#: controller key -> its design (data, not a branch: ``tests/test_layers.py``)
BUILTIN = {
    "drs-blf": Design(drs_blf_law, drs_blf_design, drs_blf_boxes),
    "pid": Design(pid_law, pid_design, pid_boxes),
    "drs-blf-i": Design(drs_blf_i_design.law, drs_blf_i_design.design, drs_blf_i_design.boxes),
}
for _key, _design in BUILTIN.items():
    register_design(_key, _design)
