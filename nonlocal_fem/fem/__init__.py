"""The FEM solver of eq. 4 (DOLFINx): meshes (:mod:`.mesh`), the weak form and its
boundary conditions (:mod:`.forms`), the Newton solve (:mod:`.solve`) and
post-processing (:mod:`.post`).
"""
