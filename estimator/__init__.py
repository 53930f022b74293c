"""armsight estimator: the multi-objective CNN (mask, robot type, base, joints) and its training.

Reads only labelled datasets (``labeler.dataset``). The model, losses and training loop arrive with the
estimator issue.
"""
