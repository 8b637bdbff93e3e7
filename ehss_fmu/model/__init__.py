"""Physics of the plant: its parameters, the hydraulics and the integrated plant."""
