"""The IMPALA encoder and camera fusion: shapes, input checks, memory layouts and camera order."""

from __future__ import annotations

import dataclasses
import shutil

import pytest
import torch

from asp.learn.vision import EMBEDDING_SUFFIX, CameraFusion, ImpalaEncoder, VisionConfig

SMALL = VisionConfig(channels=(4, 8), blocks_per_stage=1, embed_size=6)


def _images(*lead: int, size: tuple[int, int] = (12, 10), seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (*lead, *size, 3), generator=g, dtype=torch.uint8)


def test_encoder_keeps_leading_dims_and_is_nonnegative() -> None:
    enc = ImpalaEncoder((12, 10), SMALL)
    out = enc(_images(3, 2))
    assert out.shape == (3, 2, 6) and out.dtype == torch.float32
    assert (out >= 0).all()
    assert torch.allclose(out[1, 0], enc(_images(3, 2)[1:2, 0])[0], atol=1e-6)


def _twin(**options: object) -> tuple[ImpalaEncoder, ImpalaEncoder]:
    """The SMALL encoder and one with `options` changed, holding the same weights."""
    torch.manual_seed(0)
    base = ImpalaEncoder((12, 10), SMALL)
    other = ImpalaEncoder((12, 10), dataclasses.replace(SMALL, **options))
    other.load_state_dict(base.state_dict())
    return base, other


def test_channels_last_and_contiguous_layouts_compute_the_same() -> None:
    fast, plain = _twin(channels_last=False)
    x = _images(5)
    assert torch.allclose(fast(x), plain(x), atol=1e-5)


def test_encoder_rejects_float_and_wrong_sized_images() -> None:
    enc = ImpalaEncoder((12, 10), SMALL)
    with pytest.raises(ValueError, match="uint8"):
        enc(_images(2).float())
    with pytest.raises(ValueError, match="end in"):
        enc(_images(2, size=(10, 12)))
    with pytest.raises(ValueError, match="positive"):
        ImpalaEncoder((0, 10), SMALL)


def test_encoder_output_follows_the_image_and_trains() -> None:
    enc = ImpalaEncoder((12, 10), SMALL)
    a, b = _images(4, seed=1), _images(4, seed=2)
    assert not torch.allclose(enc(a), enc(b))
    enc(a).sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in enc.parameters())
    assert enc.fc.weight.grad.abs().sum() > 0


def test_fusion_concatenates_cameras_in_its_order_through_one_encoder() -> None:
    fusion = CameraFusion(("front", "wrist", "goal"), (12, 10), SMALL)
    obs = {"front": _images(2, 3, seed=1), "wrist": _images(2, 3, seed=2), "goal": _images(2, 3, seed=3),
           "robot": torch.zeros(2, 3, 5)}
    out = fusion(obs)
    assert fusion.out_size == 18 and out.shape == (2, 3, 18)
    for i, cam in enumerate(fusion.cameras):
        assert torch.allclose(out[..., 6 * i : 6 * (i + 1)], fusion.encoder(obs[cam]), atol=1e-6)
    with pytest.raises(ValueError, match="lacks camera images"):
        fusion({"front": obs["front"]})
    with pytest.raises(ValueError, match="distinct"):
        CameraFusion(("front", "front"), (12, 10), SMALL)
    with pytest.raises(ValueError, match="tuple"):
        CameraFusion("front", (12, 10), SMALL)


def test_fusion_takes_a_cameras_embedding_made_earlier_in_place_of_its_image() -> None:
    fusion = CameraFusion(("front", "wrist", "goal"), (12, 10), SMALL)
    obs = {"front": _images(4, seed=1), "wrist": _images(4, seed=2), "goal": _images(4, seed=3)}
    kept = fusion.encoder(obs["goal"])
    assert torch.allclose(fusion({**obs, "goal" + EMBEDDING_SUFFIX: kept}), fusion(obs), atol=1e-6)
    without_image = {"front": obs["front"], "wrist": obs["wrist"], "goal" + EMBEDDING_SUFFIX: torch.ones(4, 6)}
    assert torch.equal(fusion(without_image)[:, 12:], torch.ones(4, 6))  # taken as it is, not encoded


def test_mixed_precision_gives_a_float32_embedding_close_to_the_full_one() -> None:
    full, half = _twin(mixed_precision=True)
    x = _images(5)
    out = half(x)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, full(x), atol=0.05, rtol=0.05)
    out.sum().backward()
    assert half.fc.weight.grad is not None and half.fc.weight.grad.dtype == torch.float32


def test_checkpointed_chunks_give_the_same_embedding_and_gradients() -> None:
    """checkpoint_images re-encodes chunks in the backward pass: the same outputs and parameter gradients."""
    base, chunked = _twin(checkpoint_images=3)
    x = _images(2, 4, seed=3)  # 8 images: chunks of 3, 3 and 2
    out_base, out_chunked = base(x), chunked(x)
    assert out_chunked.shape == (2, 4, 6)
    assert torch.allclose(out_base, out_chunked, atol=1e-6)
    weights = torch.arange(48, dtype=torch.float32).reshape(2, 4, 6)
    (out_base * weights).sum().backward()
    (out_chunked * weights).sum().backward()
    for (name, p), q in zip(base.named_parameters(), chunked.parameters(), strict=True):
        assert torch.allclose(p.grad, q.grad, rtol=1e-5, atol=1e-6), name
    with pytest.raises(ValueError, match="checkpoint_images"):
        ImpalaEncoder((12, 10), dataclasses.replace(SMALL, checkpoint_images=-1))


@pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None,
                    reason="torch.compile's CPU code needs a C++ compiler")
def test_the_compiled_encoder_gives_the_same_embedding_and_gradients_for_each_batch_size() -> None:
    """VisionConfig.compile: the compiled encoder computes what the plain one does, at a batch size other than the
    first (the acting rows change), and the weights keep their names (checkpoints load either way)."""
    plain, compiled = _twin(compile=True)
    assert plain.state_dict().keys() == compiled.state_dict().keys()
    frames = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    for lead in (5, 3):
        x = _images(lead, seed=lead)
        out_plain, out_compiled = plain(x), compiled(x)
        torch.testing.assert_close(out_compiled, out_plain, atol=1e-5, rtol=1e-5)
        out_plain.sum().backward()
        out_compiled.sum().backward()
        for (name, p), q in zip(plain.named_parameters(), compiled.parameters(), strict=True):
            torch.testing.assert_close(q.grad, p.grad, atol=1e-5, rtol=1e-4, msg=name)
            p.grad = q.grad = None
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] > frames  # it did compile
