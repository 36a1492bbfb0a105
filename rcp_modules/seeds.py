"""Where each use of random seeds starts, so that demos, reported and tuning episodes never meet."""

__all__ = ["EVAL_SEED_OFFSET", "SEED_OFFSETS", "TUNING_SEED_OFFSET"]

EVAL_SEED_OFFSET = 1_000_000
"""The first evaluation seed of reported results; demo seeds (``data.seed`` up) stay below it."""
TUNING_SEED_OFFSET = 2_000_000
"""The first evaluation seed for choosing hyperparameters, kept apart from the reported seeds."""
SEED_OFFSETS = {"report": EVAL_SEED_OFFSET, "tuning": TUNING_SEED_OFFSET}
"""The evaluation seed sets by name, as the benchmarks' ``--eval-seeds`` gives them."""
