"""Demonstrations -> training tensors: OpenVLA's action normalisation and tokens, chunks, batches.

Actions are stored in the env's convention (gripper -1 open / +1 close); the model learns them in
OpenVLA's dataset convention (gripper 0 close / 1 open, `gripper_from_env`), arm dimensions
normalised to [-1, 1] with q01/q99 (mask true), the gripper left as is (mask false), then each value
becomes one of 256 action tokens exactly as OpenVLA's `ActionTokenizer` does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sct_core.data.dataset import Demos

N_BINS = 256
BINS = np.linspace(-1.0, 1.0, N_BINS)


def quantile_stats(x: np.ndarray, mask: list[bool] | None = None) -> dict:
    """OpenVLA's dataset_statistics entry for one array (frames, dims)."""
    stats = {
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "max": x.max(0).tolist(),
        "min": x.min(0).tolist(),
        "q01": np.quantile(x, 0.01, axis=0).tolist(),
        "q99": np.quantile(x, 0.99, axis=0).tolist(),
    }
    if mask is not None:
        stats["mask"] = list(mask)
    return stats


def raw_actions(env_actions: np.ndarray) -> np.ndarray:
    """Env actions (N, 7) -> OpenVLA's dataset convention (vectorised `gripper_from_env`)."""
    a = np.asarray(env_actions, np.float64).copy()
    a[:, -1] = (1.0 - np.sign(a[:, -1])) / 2.0
    return a


def norm_stats(demos: Demos, frames: np.ndarray) -> dict:
    """Action and proprio statistics over the training frames, OpenVLA's layout."""
    action = raw_actions(demos.action[frames])
    return {
        "action": quantile_stats(action, [True] * 6 + [False]),
        "proprio": quantile_stats(demos.state[frames].astype(np.float64)),
        "num_transitions": int(len(frames)),
        "num_trajectories": int(len(np.unique(demos.episode_index[frames]))),
    }


def action_token_index(env_actions: np.ndarray, stats: dict) -> np.ndarray:
    """Env actions (..., 7) -> index j of the action token `vocab_size - 256 + j` (0..255)."""
    shape = env_actions.shape
    a = raw_actions(env_actions.reshape(-1, shape[-1]))
    low, high, mask = (np.asarray(stats["action"][k]) for k in ("q01", "q99", "mask"))
    normed = np.where(mask, 2.0 * (a - low) / np.maximum(high - low, 1e-8) - 1.0, a)
    bins = np.digitize(np.clip(normed, -1.0, 1.0), BINS)  # 1..256, OpenVLA's ActionTokenizer
    return (N_BINS - bins).reshape(shape).astype(np.int64)


def chunk_indices(demos: Demos, chunk: int) -> np.ndarray:
    """(N, chunk) frame indices of the next `chunk` actions, the episode's last one repeated past its end."""
    ep = demos.episode_index
    last = np.empty(len(ep), np.int64)
    for e in np.unique(ep):
        where = np.flatnonzero(ep == e)
        last[where] = where[-1]
    idx = np.arange(len(ep))[:, None] + np.arange(chunk)[None]
    return np.minimum(idx, last[:, None])


@dataclass
class Tensors:
    """What a training step reads: images uint8 (N, 3C, S, S), state, token targets, prompt ids."""

    images: torch.Tensor
    state: torch.Tensor
    targets: torch.Tensor  # (N, chunk, 7) token indices
    input_ids: torch.Tensor  # (N, L) per-frame prompt ids (padded)
    attention_mask: torch.Tensor


def build_tensors(demos: Demos, stats: dict, tokenizer, chunk: int, cameras: tuple[str, ...]) -> Tensors:
    from sct_core.policies.openvla_conventions import openvla_prompt

    images = torch.cat([torch.from_numpy(demos.images[c]).permute(0, 3, 1, 2) for c in cameras], dim=1)
    targets = action_token_index(demos.action[chunk_indices(demos, chunk)], stats)
    tasks = sorted(demos.instructions)
    enc = tokenizer([openvla_prompt(demos.instructions[t]) for t in tasks], padding=True, return_tensors="pt")
    row = {t: i for i, t in enumerate(tasks)}
    which = torch.as_tensor([row[int(t)] for t in demos.task_index])
    return Tensors(
        images=images.contiguous(),
        state=torch.from_numpy(demos.state).float(),
        targets=torch.from_numpy(targets),
        input_ids=enc["input_ids"][which],
        attention_mask=enc["attention_mask"][which],
    )


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """DrQ's random-shift augmentation: replicate-pad by `pad`, crop back at a random offset per sample."""
    if pad == 0:
        return images
    b, _, h, w = images.shape
    padded = torch.nn.functional.pad(images, (pad, pad, pad, pad), mode="replicate")
    dx, dy = torch.randint(0, 2 * pad + 1, (2, b), generator=generator).tolist()
    return torch.stack([padded[i, :, dy[i] : dy[i] + h, dx[i] : dx[i] + w] for i in range(b)])


def to_pixels(images_u8: torch.Tensor) -> torch.Tensor:
    """uint8 -> the processor's normalisation (mean 0.5, std 0.5): [-1, 1] float32."""
    return images_u8.float().div_(127.5).sub_(1.0)


def soft_targets(targets: torch.Tensor, sigma: float) -> torch.Tensor:
    """Token indices (...,) -> Gaussian label distributions over the 256 tokens (HL-Gauss style)."""
    grid = torch.arange(N_BINS, dtype=torch.float32)
    logits = -((grid - targets[..., None].float()) ** 2) / (2 * sigma**2)
    return logits.softmax(-1)
