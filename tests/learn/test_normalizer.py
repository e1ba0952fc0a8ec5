"""RunningNorm: batched merge equals the statistics of all data; masks, clipping, state dict."""

from __future__ import annotations

import torch

from asp.learn.normalizer import RunningNorm


def test_chunked_updates_match_full_statistics() -> None:
    g = torch.Generator().manual_seed(0)
    data = torch.randn(300, 4, generator=g) * torch.tensor([1.0, 10.0, 0.1, 3.0]) + 7.0
    norm = RunningNorm(4)
    for chunk in (data[:1], data[1:50], data[50:51], data[51:]):
        norm.update(chunk)
    d64 = data.double()
    torch.testing.assert_close(norm.mean, d64.mean(0))
    torch.testing.assert_close(norm.var, d64.var(0, unbiased=False))
    assert norm.count.item() == 300
    out = norm(data)
    torch.testing.assert_close(out.mean(0), torch.zeros(4), atol=1e-4, rtol=0)
    assert out.dtype == torch.float32


def test_mask_skips_rows_and_leading_dims_flatten() -> None:
    g = torch.Generator().manual_seed(1)
    x = torch.randn(3, 5, 2, generator=g)
    mask = torch.rand(3, 5, generator=g) < 0.5
    mask[0, 0] = True
    norm = RunningNorm(2)
    norm.update(x, mask)
    torch.testing.assert_close(norm.mean, x[mask].double().mean(0))
    assert norm.count.item() == mask.sum().item()
    before = norm.mean.clone()
    norm.update(x, torch.zeros_like(mask))
    torch.testing.assert_close(norm.mean, before)


def test_identity_before_update_and_clipping() -> None:
    norm = RunningNorm(1)
    torch.testing.assert_close(norm(torch.tensor([[0.5]])), torch.tensor([[0.5]]), atol=1e-6,
                               rtol=0)
    norm.update(torch.tensor([[0.0], [2.0]]))
    assert norm(torch.tensor([[1000.0]])).item() == 5.0
    assert norm(torch.tensor([[-1000.0]])).item() == -5.0


def test_state_dict_round_trip() -> None:
    a, b = RunningNorm(3), RunningNorm(3)
    a.update(torch.randn(20, 3))
    b.load_state_dict(a.state_dict())
    x = torch.randn(4, 3)
    torch.testing.assert_close(a(x), b(x))
    assert b.count.item() == 20


def test_reduce_merges_the_batches_of_every_process() -> None:
    """Two processes holding the same rows (a reduce that doubles) give the statistics of both batches together."""
    g = torch.Generator().manual_seed(2)
    x = torch.randn(10, 3, generator=g) * 4.0 + 1.0
    mask = torch.ones(10, dtype=torch.bool)
    mask[7] = False
    shared, alone = RunningNorm(3), RunningNorm(3)
    for norm in (shared, alone):
        norm.update(x[:4])
    shared.update(x[4:], mask[4:], reduce=lambda t: 2 * t)
    alone.update(torch.cat([x[4:], x[4:]]), torch.cat([mask[4:], mask[4:]]))
    torch.testing.assert_close(shared.mean, alone.mean)
    torch.testing.assert_close(shared.var, alone.var)
    assert shared.count.item() == alone.count.item() == 4 + 2 * 5
