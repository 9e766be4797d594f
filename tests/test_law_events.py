"""The table's constraint events are never below what the controller FMU itself counts.

The DRS-BLF and DRS-BLF-I FMUs count the excursions of their own errors e_j beyond rho_j
(``controller.constraint_events``); the table counts the excursions of the same e_j in the
recording (``constraint_events``, docs/metrics.md). With a velocity bound tight enough that
the law's e_2 = v - v_ref - u1 leaves it, both counts are positive and the table's is at
least the FMU's, in both interfaces.
"""

from __future__ import annotations

import pytest

import emla_cosim
from emla_spec.registry import TORQUE, VOLTAGE


@pytest.mark.slow
@pytest.mark.parametrize("interface", [VOLTAGE.key, TORQUE.key])
@pytest.mark.parametrize("controller", ["drs-blf", "drs-blf-i"])
def test_table_count_is_never_below_the_fmus_own_count(fmu_dir, interface, controller):
    scn = emla_cosim.load_scenario("short", interface=interface)
    scn.duration = 6.0
    res = emla_cosim.run(
        scn,
        controller=controller,
        gains=[{"rho_2": 0.004}],
        fmu_dir=fmu_dir,
    )
    reported = res.metrics["constraint_events_reported"]
    assert reported > 0, "the tight rho_2 should make the FMU count events"
    assert res.metrics["constraint_events"] >= reported
    # the law's own e_2 is what crossed, and the table says so
    assert res.metrics["excursions_2"] > 0
    assert res.metrics["peak_law_e2_over_rho2"] >= 1.0
