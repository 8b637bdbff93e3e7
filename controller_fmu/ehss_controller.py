"""pythonfmu slave script of the controller FMU (the class: ehss_fmu.fmi.controller_slave).

pythonfmu compiles and runs this script at every fmi2Instantiate to find the slave class
(the one with the longest inheritance chain), so it stays a few lines: the class body
lives in ehss_fmu.fmi (compiled here, it costs about 3.5 ms per controller instance).
"""

from ehss_fmu.fmi.controller_slave import ControllerSlave
from ehss_fmu.fmi.slave import keep_namespace

keep_namespace(globals())  # pythonfmu releases a reference to it per instance (see there)


class EhssController(ControllerSlave):
    """NDO-ANC (or a baseline: anc, bc, smc, pid) position controller of the EHSS."""
