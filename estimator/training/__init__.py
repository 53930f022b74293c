"""Training: config.py (TrainConfig, checked when made), build.py (network, split, optimiser, baseline), loop.py
(the epochs, checkpoints, resume), transfer.py, distributed.py. Imports everything below it.
"""
