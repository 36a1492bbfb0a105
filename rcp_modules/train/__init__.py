"""Training and evaluation: Trainer, PolicySpec, checkpoints, torchrun, robosuite evaluation, the recipe."""
