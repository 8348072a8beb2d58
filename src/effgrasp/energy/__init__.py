"""Physics energies (ERF, SPF, SRF) for guidance and evaluation."""
