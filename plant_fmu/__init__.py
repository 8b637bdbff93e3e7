"""The thin pythonfmu slave of the EHSS plant (built into plant.fmu by ``ehss build``)."""
