"""FMI machinery: variable tables, the slave base, metadata, FMU and SSP build."""
