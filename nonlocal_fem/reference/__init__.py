"""References the FEM solver is checked against: closed forms (:mod:`.analytic`), the
1-d boundary-value problem solved by SciPy (:mod:`.bvp`) and the integral form, eq. 3
(:mod:`.integral`).
"""
