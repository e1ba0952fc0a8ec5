"""The hybrid policy's vision module: the IMPALA CNN (Espeholt et al. 2018) and a fusion of cameras.

The paper (appendix B.2) uses "the same model architecture as in IMPALA" for its vision module,
shared between the policy and the value network. The encoder takes uint8 images (..., H, W, 3)
as they come from the backends' ``render`` (and sit in the rollout storage), and converts them
inside: the float copy exists only in the forward pass, so storage and transfers stay uint8.
The NHWC images are read as NCHW views in channels-last memory, so no transpose copy is made
when the convolutions run channels-last.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint


@dataclass(frozen=True)
class VisionConfig:
    """Sizes of the IMPALA encoder (the paper's defaults: channels 16, 32, 32 and a 256-unit output)."""

    channels: tuple[int, ...] = (16, 32, 32)
    """output channels of each residual stage (each stage halves the image)"""
    blocks_per_stage: int = 2
    """residual blocks in each stage (IMPALA: 2)"""
    embed_size: int = 256
    """width of the per-camera embedding after the final linear layer"""
    channels_last: bool = True
    """run the convolutions in channels-last memory (NHWC images are already laid out that way)"""
    mixed_precision: bool = False
    """run the CNN under bfloat16 autocast (its embedding comes back float32); for the GPU, where it is to be measured"""
    checkpoint_images: int = 0
    """with gradients on, encode images in chunks of this many and keep none of a chunk's activations for the
    backward pass, which encodes each chunk again (0: keep them all). The update's peak then holds one chunk's
    activations instead of the minibatch's: at 96x96 those are about 2.6 MB an image (bench/vision_memory.py), and
    blocks1's minibatches hold 49,152 of Bob's images"""
    normalize: bool = False
    """standardize the fused embedding feature by feature with running statistics, as the state features are,
    before the MLPs take it. The raw embedding of the run's scenes varies little from image to image (the block is a
    few pixels): 0.002 across front images for the paper's IMPALA at its initial weights, against unit variation for
    the normalized state (bench/hybrid_cnn.py, docs/results.md, session 30). Leave mixed_precision off with it: in
    an H100 run under both, the CNN's features grew an offset (13.6 against 0.005 of variation across images) that
    bfloat16 cannot resolve, and the block's place was lost in bfloat16 (14.0 cm) but kept in float32 (2.9 cm).
    Statistics of each update alone, tried instead, let the CNN's scale run away on the CPU (session 31)"""
    compile: bool = False
    """run the encoder under torch.compile (any batch size), which fuses its ReLUs, residual adds, pooling and the
    uint8 conversion: compiled for one batch shape, its forward ran 1.5x as fast on an H200 (docs/benchmarks.md,
    session 28). The first batches wait for the compiler (tens of seconds)"""


RUN_OPTIONS = ("channels_last", "mixed_precision", "checkpoint_images", "compile")
"""VisionConfig's fields that set how the encoder runs, not its weights: agents trained with one setting start a run
with another (--init-from)"""


class _Residual(nn.Module):
    """IMPALA's residual block: x + conv(relu(conv(relu(x))))."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv0 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        """The block's output, the input's shape."""
        return x + self.conv1(torch.relu(self.conv0(torch.relu(x))))


class _Stage(nn.Module):
    """Conv 3x3, max-pool 3x3 stride 2, then residual blocks: one IMPALA stage."""

    def __init__(self, in_channels: int, out_channels: int, num_blocks: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 3, padding=1)
        self.pool = nn.MaxPool2d(3, stride=2, padding=1)
        self.blocks = nn.Sequential(*(_Residual(out_channels) for _ in range(num_blocks)))

    def forward(self, x: Tensor) -> Tensor:
        """(N, C_in, H, W) -> (N, C_out, ceil(H/2), ceil(W/2))."""
        return self.blocks(self.pool(self.conv(x)))


def _out_size(size: int, num_stages: int) -> int:
    for _ in range(num_stages):
        size = (size + 1) // 2
    return size


class ImpalaEncoder(nn.Module):
    """IMPALA CNN over uint8 images (..., H, W, 3): residual stages, ReLU, flatten, linear, ReLU -> (..., embed)."""

    def __init__(self, image_size: tuple[int, int], config: VisionConfig | None = None) -> None:
        """Build the encoder for images of `image_size` (H, W); the flatten width follows from it."""
        super().__init__()
        config = config or VisionConfig()
        if not config.channels or min(config.channels) < 1:
            raise ValueError(f"VisionConfig.channels must be positive integers, got {config.channels}")
        if config.checkpoint_images < 0:
            raise ValueError(f"VisionConfig.checkpoint_images must be 0 (off) or positive, got {config.checkpoint_images}")
        height, width = int(image_size[0]), int(image_size[1])
        if height < 1 or width < 1:
            raise ValueError(f"image_size must be positive (H, W), got {image_size}")
        self.image_size = (height, width)
        self.config = config
        stages: list[nn.Module] = []
        in_channels = 3
        for out_channels in config.channels:
            stages.append(_Stage(in_channels, out_channels, config.blocks_per_stage))
            in_channels = out_channels
        self.stages = nn.Sequential(*stages)
        flat = in_channels * _out_size(height, len(stages)) * _out_size(width, len(stages))
        self.fc = nn.Linear(flat, config.embed_size)
        if config.channels_last:
            self.stages.to(memory_format=torch.channels_last)

    @property
    def embed_size(self) -> int:
        """Width of one image's embedding."""
        return self.config.embed_size

    def forward(self, images: Tensor) -> Tensor:
        """Embed uint8 images (..., H, W, 3) into float (..., embed); scaling to [0, 1] happens here."""
        if images.dtype != torch.uint8:
            raise ValueError(f"images must be uint8 (..., H, W, 3), got {images.dtype}")
        if tuple(images.shape[-3:]) != (*self.image_size, 3):
            raise ValueError(f"images must end in {(*self.image_size, 3)}, got shape {tuple(images.shape)}")
        lead = images.shape[:-3]
        flat = images.reshape(-1, *images.shape[-3:])
        chunk = self.config.checkpoint_images
        if chunk > 0 and torch.is_grad_enabled() and flat.shape[0] > chunk:
            out = torch.cat([checkpoint(self._embed, part, use_reentrant=False) for part in flat.split(chunk)])
        else:
            out = self._embed(flat)
        return out.reshape(*lead, self.embed_size)

    def _embed(self, images: Tensor) -> Tensor:
        """(B, H, W, 3) uint8 -> (B, embed) in the weights' dtype, compiled where the config asks."""
        return (_compiled_embed() if self.config.compile else _embed_images)(self, images)


def _embed_images(encoder: ImpalaEncoder, images: Tensor) -> Tensor:
    """(B, H, W, 3) uint8 -> (B, embed) through `encoder`: a function of the encoder, so that one compiled graph
    serves every encoder (both roles', their copies) and a deep copy of one holds no compiled state."""
    x = images.permute(0, 3, 1, 2)
    dtype = encoder.fc.weight.dtype
    x = x.to(dtype) * (1.0 / 255.0)
    x = x.contiguous(memory_format=torch.channels_last if encoder.config.channels_last else torch.contiguous_format)
    with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=encoder.config.mixed_precision):
        x = torch.relu(encoder.stages(x)).flatten(1)
        out = torch.relu(encoder.fc(x))
    return out.to(dtype)


@functools.cache
def _compiled_embed() -> Callable[[ImpalaEncoder, Tensor], Tensor]:
    """_embed_images under torch.compile, for any batch size (the acting rows change from step to step); made on first
    use, so that runs without VisionConfig.compile never load the compiler."""
    return torch.compile(_embed_images, dynamic=True)


FRAME_SUFFIX = "_frame"
"""obs[camera + FRAME_SUFFIX]: which of a held camera's distinct frames each step shows (CameraFusion)"""
EMBEDDING_SUFFIX = "_embedding"
"""obs[camera + EMBEDDING_SUFFIX]: a camera's embedding made earlier (collection keeps Bob's goal's for his whole
turn), taken as it is instead of encoding obs[camera] again (CameraFusion)"""
FUSED_EMBEDDING = "cameras" + EMBEDDING_SUFFIX
"""obs[FUSED_EMBEDDING]: every camera's embedding fused (..., out_size), made earlier (PPO.update's epochs past the
CNN's last training one), taken as it is in place of all the images (CameraFusion)"""


class CameraFusion(nn.Module):
    """One IMPALA encoder over several cameras, their embeddings concatenated in a fixed camera order.

    The cameras go through the encoder in one batched call (one set of kernels, not one per
    camera); the concatenation keeps which embedding came from which camera.
    """

    def __init__(self, cameras: tuple[str, ...], image_size: tuple[int, int],
                 config: VisionConfig | None = None) -> None:
        """Fuse `cameras` (observation keys, e.g. front, wrist, goal) of images `image_size` (H, W)."""
        super().__init__()
        if isinstance(cameras, str) or not cameras:
            raise ValueError(f"cameras must be a non-empty tuple of names, got {cameras!r}")
        if len(set(cameras)) != len(cameras):
            raise ValueError(f"cameras must be distinct, got {cameras!r}")
        self.cameras = tuple(cameras)
        self.encoder = ImpalaEncoder(image_size, config)

    @property
    def out_size(self) -> int:
        """Width of the fused embedding: cameras times the encoder's embedding."""
        return len(self.cameras) * self.encoder.embed_size

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        """Fused float (..., out_size) from the uint8 images obs[camera] (..., H, W, 3).

        A camera whose image is held over many steps (Bob's goal) may come as its distinct frames (K, H, W, 3) with
        obs[camera + FRAME_SUFFIX] (...) long, the frame of each step: each frame is then encoded once. Or as its
        embedding already made, obs[camera + EMBEDDING_SUFFIX] (..., embed): then it is not encoded here at all.
        obs[FUSED_EMBEDDING] is returned as it is.
        """
        if FUSED_EMBEDDING in obs:
            return obs[FUSED_EMBEDDING]
        missing = [c for c in self.cameras if c not in obs and c + EMBEDDING_SUFFIX not in obs]
        if missing:
            raise ValueError(f"observation lacks camera images {missing}; has {sorted(obs)}")
        given = [c + EMBEDDING_SUFFIX in obs for c in self.cameras]
        if any(given):
            encode = [c for c, g in zip(self.cameras, given, strict=True) if not g]
            embs = iter(self.encoder(torch.stack([obs[c] for c in encode], 0)).unbind(0) if encode else ())
            return torch.cat([obs[c + EMBEDDING_SUFFIX] if g else next(embs)
                              for c, g in zip(self.cameras, given, strict=True)], -1)
        framed = [c + FRAME_SUFFIX in obs for c in self.cameras]
        if not any(framed):
            return torch.cat(self.encoder(torch.stack([obs[c] for c in self.cameras], 0)).unbind(0), -1)
        lead = obs[self.cameras[framed.index(True)] + FRAME_SUFFIX].shape
        flat = [obs[c] if f else obs[c].reshape(-1, *obs[c].shape[-3:]) for c, f in zip(self.cameras, framed, strict=True)]
        embs = self.encoder(torch.cat(flat)).split([x.shape[0] for x in flat])
        return torch.cat([e[obs[c + FRAME_SUFFIX]] if f else e.reshape(*lead, -1)
                          for c, f, e in zip(self.cameras, framed, embs, strict=True)], -1)
