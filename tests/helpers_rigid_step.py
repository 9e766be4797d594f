"""The random starts of a rigid plant step shared by the bit-equality tests of the typed
step (test_plant_reference.py) and of its compiled form (test_compiled_step_bits.py)."""

from __future__ import annotations

import numpy as np

from plant_model.model import EmlaModel


def rigid_step_cases(model: EmlaModel, count: int, seed: int = 11):
    """``count`` random starts of a rigid step, (iq, lam, x, v, u_q, u_d, F_L, t0, n): all
    currents and commands, small currents (the dead-time rule adds sub-steps), the stick
    band, both signs of the load and both zeros (tests/test_plant_reference.py,
    tests/test_compiled_step_bits.py)."""
    P = model.P
    rng = np.random.default_rng(seed)
    for k in range(count):
        iq, lam, xm, vm = (
            rng.normal(0, 30),
            0.25 + rng.normal(0, 0.02),
            rng.uniform(0, 0.3),
            rng.normal(0, 0.05),
        )
        uq, ud, FL, t0 = (
            rng.normal(0, 200),
            rng.normal(0, 50),
            rng.normal(0, 2e4),
            rng.uniform(0, 10),
        )
        if k % 5 == 4:  # small currents: the dead-time rule adds sub-steps
            iq, lam = rng.normal(0, 0.3), model.psi + rng.normal(0, 1e-3)
        if k % 3 == 1:  # in and around the stick band, torques in and past breakaway
            iq, vm, uq = rng.normal(0, 3), rng.normal(0, P.v_stick), rng.normal(0, 5)
            if k % 2:
                vm = 0.0
        FL = (0.0, -0.0, FL, -abs(FL))[k % 4]  # both signs of the load, and both zeros
        yield iq, lam, xm, vm, uq, ud, FL, t0, int(rng.integers(1, 7))
