"""Experiments: success grids of recipe runs, sweeps over one setting, their summaries and the
paired statistics. Built on ``train/`` and ``deploy/``; nothing in the library imports them."""
