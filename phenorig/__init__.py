"""phenorig — acquisition and analysis for 3D plant phenotyping rigs.

This top package is the CLI layer; it stays import-light because every ``phenorig.*`` layer is a
sub-package of it and imports it first.
"""

from phenorig._version import __version__

__all__ = ["__version__"]
