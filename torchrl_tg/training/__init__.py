"""The training graph behind ``train.py``: config schemas, factories, evaluation, checkpoints.

Import the submodules directly (``torchrl_tg.training.factories`` etc.); this package keeps its
``__init__`` light so that ``torchrl_tg.training.config`` can be imported without torchrl.
"""
