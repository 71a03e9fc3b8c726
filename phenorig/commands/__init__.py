"""One module per CLI verb (see :mod:`phenorig.cli`)."""
