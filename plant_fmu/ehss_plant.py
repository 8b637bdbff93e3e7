"""pythonfmu slave script of the plant FMU (the class: ehss_fmu.fmi.plant_slave).

pythonfmu compiles and runs this script at every fmi2Instantiate to find the slave class
(the one with the longest inheritance chain), so it stays a few lines: the class body
lives in ehss_fmu.fmi (compiled here, it costs about 3.5 ms per controller instance).
"""

from ehss_fmu.fmi.plant_slave import PlantSlave
from ehss_fmu.fmi.slave import keep_namespace

keep_namespace(globals())  # pythonfmu releases a reference to it per instance (see there)


class EhssPlant(PlantSlave):
    """Valve-controlled hydraulic cylinder (y, v, p_L) driven by the valve command u."""
