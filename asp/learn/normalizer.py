"""Running observation normalizer, so that features of any scale reach the network near unit."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

Reduce = Callable[[Tensor], Tensor]
"""Sums a tensor over all training processes (an all-reduce); every process gets the same result."""


class RunningNorm(nn.Module):
    """Running mean/variance of a feature vector; normalizes and clips to +-clip.

    Statistics live in float64 buffers (so they are in ``state_dict`` and move with ``.to``)
    and are merged batch by batch with the parallel (Chan et al.) form of Welford's update.
    Before the first update the mean is 0 and the variance 1, so normalizing is the identity
    (up to clipping).
    """

    def __init__(self, dim: int, eps: float = 1e-8, clip: float = 5.0) -> None:
        """Make a normalizer for vectors of ``dim`` features."""
        super().__init__()
        if dim < 0:
            raise ValueError(f"dim must be >= 0, got {dim}")
        self.dim = dim
        self.eps = eps
        self.clip = clip
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    def _rows(self, x: Tensor, mask: Tensor | None) -> Tensor:
        if x.shape[-1] != self.dim:
            raise ValueError(f"expected last dim {self.dim}, got shape {tuple(x.shape)}")
        rows = x.reshape(-1, self.dim)
        if mask is None:
            return rows
        if mask.shape != x.shape[:-1]:
            raise ValueError(
                f"mask shape {tuple(mask.shape)} must equal x.shape[:-1] = {tuple(x.shape[:-1])}"
            )
        return rows[mask.reshape(-1).to(torch.bool)]

    @torch.no_grad()
    def update(self, x: Tensor, mask: Tensor | None = None, reduce: Reduce | None = None) -> None:
        """Merge the rows of ``x`` (..., dim) into the statistics, skipping rows with mask False.

        With ``reduce`` (a sum over processes) the batch is every process's rows together, so
        that the normalizers of data-parallel processes stay identical.
        """
        rows = self._rows(x, mask).to(torch.float64)
        stats = torch.cat([rows.new_tensor([rows.shape[0]]), rows.sum(0)])
        if reduce is not None:
            stats = reduce(stats)
        n = float(stats[0])
        if n == 0:
            return
        batch_mean = stats[1:] / n
        squares = (rows - batch_mean).square().sum(0)
        if reduce is not None:
            squares = reduce(squares)
        batch_var = squares / n
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta.square() * self.count * n / total
        self.mean.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: Tensor) -> Tensor:
        """Return ``clip((x - mean) / sqrt(var + eps), -clip, clip)`` in x's dtype."""
        mean = self.mean.to(x.dtype)
        std = torch.sqrt(self.var + self.eps).to(x.dtype)
        return ((x - mean) / std).clamp(-self.clip, self.clip)
