"""Hand-eye calibration: the result record (``result.py``); solvers arrive with the calibrate command."""
