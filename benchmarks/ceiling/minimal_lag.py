"""First-order lag  y(t+h) = a y(t) + K (1 - a) u(t),  a = exp(-h/T),  as the smallest
pythonfmu co-simulation slave: pythonfmu's own variable access, a ``do_step`` of two
lines, no checks and no logging.  The pythonfmu ceiling of ``benchmarks/bench_cosim.py``
(what an FMU's side of the exchange costs through pythonfmu's bridge and this master,
without the contract checks of ``tests/fixtures/lag_fmu.py`` and of the product's FMUs).
"""

import math

from pythonfmu import Fmi2Slave

from fmu_src.registration import register_table
from fmu_src.vartable import Var

TABLE = (
    Var("u", "input", "continuous", start=0.0, unit="1", description="Lag input"),
    Var(
        "y",
        "output",
        "continuous",
        unit="1",
        description="Lag output",
        depends_on=(),
        initial_depends_on=(),
    ),
    Var(
        "T",
        "parameter",
        "fixed",
        start=0.05,
        unit="s",
        min=1e-6,
        max=1e3,
        description="Time constant",
    ),
    Var("K", "parameter", "fixed", start=1.0, unit="1", min=-1e6, max=1e6, description="Gain"),
)


class MinimalLag(Fmi2Slave):
    author = "emla-cosim"
    description = "First-order lag, the smallest pythonfmu slave (benchmark ceiling)"
    # to the patched bridge: pythonfmu's get_*/set_* only read the value-reference lists
    reuse_value_reference_lists = True

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.y, self.T, self.K = 0.0, 0.0, 0.05, 1.0
        register_table(self, TABLE)

    def do_step(self, current_time, step_size):
        a = math.exp(-step_size / self.T)
        self.y = a * self.y + self.K * (1.0 - a) * self.u
        return True
