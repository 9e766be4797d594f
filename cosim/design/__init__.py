"""Controller design around the sampled-data loop: the linearised laws, their stability
limits with the drive's timing, the design values of the loop gains and the tuning's search
boxes.  Each controller's law, design and boxes are registered here under its key
(``cosim.design.catalog``); ``emla_spec.registry`` does not name them.

Imports ``cosim.base`` and ``cosim.system``.
"""

from cosim.design import builtin as _builtin  # noqa: F401  (registers the product's designs)
