"""Baseline policies behind the same keys, actor and loss interface as RCP (TorchRL's ACT)."""
