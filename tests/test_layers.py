"""The token-row layout of the transformer blocks: the same attention as on ``[B, T, D]``."""

import torch

from rcp_modules.policy.generator import GeneratorBlock
from rcp_modules.policy.layers import MultiHeadAttention, SelfAttentionBlock

D, HEADS = 32, 4


def test_self_attend_on_rows_matches_sequences():
    torch.manual_seed(0)
    attn = MultiHeadAttention(D, HEADS).eval()
    x = torch.randn(3, 7, D)  # [B, T, D]
    with torch.no_grad():
        expected = attn(x)  # [B, T, D]
        rows = attn.self_attend(x.reshape(-1, D), 7)  # [B*T, D]
        keep = torch.tensor([2, 4, 6])
        kept = attn.self_attend(x.reshape(-1, D), 7, keep)  # [B*3, D]
    torch.testing.assert_close(rows.reshape(3, 7, D), expected)
    torch.testing.assert_close(kept.reshape(3, 3, D), expected[:, keep])


def test_rows_of_different_sequences_do_not_mix():
    torch.manual_seed(0)
    block = SelfAttentionBlock(D, HEADS, 2 * D).eval()
    x = torch.randn(2, 5, D)
    y = x.clone()
    y[1] += 1.0  # only the second sequence changes
    with torch.no_grad():
        a = block(x.reshape(-1, D), 5).reshape(2, 5, D)
        b = block(y.reshape(-1, D), 5).reshape(2, 5, D)
    torch.testing.assert_close(a[0], b[0])
    assert (a[1] - b[1]).abs().max() > 1e-3


def test_generator_block_keep_computes_the_kept_positions_only():
    """A block given ``keep`` returns exactly the kept rows of the full block's output."""
    torch.manual_seed(0)
    block = GeneratorBlock(D, HEADS, 2 * D).eval()
    b, n, p = 2, 3, 7
    x = torch.randn(b * n * p, D)
    memory_kv = block.cross_attn.project_kv(torch.randn(b, 5, D))
    keep = torch.tensor([2, 4, 5, 6])
    with torch.no_grad():
        full = block(x, memory_kv, n, p).reshape(b * n, p, D)
        kept = block(x, memory_kv, n, p, keep)
    assert kept.shape == (b * n * len(keep), D)
    torch.testing.assert_close(kept.reshape(b * n, len(keep), D), full[:, keep])
