"""ehss-fmu: NDO-based adaptive neural control of an electro-hydraulic servo system.

The core (this package) is pure Python + numpy: plant, references, controllers and an
in-process closed loop. The FMU wrappers, SSP files and the fmpy master build on it.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    # One source for the number: pyproject.toml, through the installed metadata.
    __version__ = version("ehss-fmu")
except PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"
