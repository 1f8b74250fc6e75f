"""Calibration and validation, the only layer that reads DEM data: fits
(:mod:`.fits`), the reader of the arrays ``dem_reference.export`` writes
(:mod:`.dem_data`), the calibration from DEM runs (:mod:`.calibrate`) and the
validation against a DEM dataset (:mod:`.validate`).
"""
