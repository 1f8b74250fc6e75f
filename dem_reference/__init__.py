"""Bundled 2D discrete-element reference for the non-local rheology solver.

The data path is one-way: an engine adapter (``dem_reference.engines``) produces
:class:`~dem_reference.snapshot.Snapshot` objects made of plain NumPy arrays; all
measurement (stress, profiles, clusters) works on those arrays only.
"""

from dem_reference.snapshot import Box, Snapshot

__all__ = ["Box", "Snapshot"]
