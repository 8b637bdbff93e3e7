"""The thin pythonfmu slave of the EHSS controller (built into controller.fmu by ``ehss build``)."""
