"""The model: local laws mu(I) with their inverses, the grain, cluster-size closures
ell(I) (:mod:`.rheology`), the stress sources of the canonical flows (:mod:`.flows`) and
the allowed ranges of user-given numbers (:mod:`.ranges`).
Pure functions on NumPy arrays or UFL expressions; DOLFINx only for the ``Constant`` a
closure parameter becomes in a UFL form (:func:`.rheology.parameter`).
"""
