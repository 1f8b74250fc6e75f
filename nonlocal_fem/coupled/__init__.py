"""The coupled anti-plane solver: momentum balance and eq. 4 solved together for the
velocity and the fluidity (:mod:`.solver`), with its weak forms (:mod:`.forms`).
"""
