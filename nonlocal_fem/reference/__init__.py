"""References the FEM solver is checked against: closed forms (:mod:`.analytic`), the
1-d boundary-value problem solved by SciPy (:mod:`.bvp`) and the integral form, eq. 3
(:mod:`.integral`); the flow rates of the coupled solver on its benchmark sections, pinned
before a change of its algorithm (:mod:`.flow_rates`).
"""
