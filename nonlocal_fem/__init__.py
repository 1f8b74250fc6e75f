"""Non-local rheology of dense granular flows with FEniCSx.

Solves the non-local shear-rate relation of Kharel & Rognon (eq. 4),
``gdot - gdot_b = c ell^2 Laplacian(gdot)``, coupled to a local law mu(I)
(which gives gdot_b from the stress) and a cluster-size closure ell(I).
"""

__version__ = "0.1.0"
