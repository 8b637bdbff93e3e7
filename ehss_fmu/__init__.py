"""ehss-fmu: NDO-based adaptive neural control of an electro-hydraulic servo system.

The core (this package) is pure Python + numpy: plant, references, controllers and an
in-process closed loop. The FMU wrappers, SSP files and the fmpy master build on it.
"""

__version__ = "0.1.0"
