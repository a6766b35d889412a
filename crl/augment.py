"""D5: random-crop augmentation of the actor's behaviour-cloning inputs (paper Sec. 3.2, Table 2).

torchvision's RandomCrop draws one offset per call; the authors draw one offset per sample, shared by that
sample's observation and goal, so the crop is written here as one batched gather.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def random_crop(images: torch.Tensor, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Pad (B, C, H, W) images by `pad` pixels replicating the edges, crop back to (H, W) at a random offset
    drawn independently per sample. Stack a sample's observation and goal on channels to share its offset."""
    if pad == 0:
        return images
    b, _, h, w = images.shape
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    offsets = torch.randint(0, 2 * pad + 1, (b, 2), generator=generator, device=images.device)
    rows = offsets[:, :1] + torch.arange(h, device=images.device)  # (B, H)
    cols = offsets[:, 1:] + torch.arange(w, device=images.device)  # (B, W)
    batch = torch.arange(b, device=images.device)[:, None, None]
    cropped = padded.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]]  # (B, H, W, C)
    return cropped.permute(0, 3, 1, 2)


def maybe_random_crop(obs: torch.Tensor, goals: torch.Tensor, prob: float, pad: int,
                      generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """With probability `prob` (one coin flip for the whole batch) crop obs and goals with shared offsets."""
    coin = torch.rand((), generator=generator, device=obs.device)
    if prob <= 0 or coin.item() >= prob:
        return obs, goals
    c = obs.shape[1]
    cropped = random_crop(torch.cat([obs, goals], dim=1), pad, generator)
    return cropped[:, :c], cropped[:, c:]
