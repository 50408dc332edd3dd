"""Which pixels drove one action dimension of a local torch policy (gradient x input, integrated gradients).

For a policy on the OpenVLA path (`OpenVLAPolicy`, e.g. the tiny VLA) whose model's `forward`
returns action-token logits `(B, chunk, action_dim, n_bins)` (the tiny VLA's does). The scalar
explained is the expected normalised action of dimension `action_dim` at the chunk's first step,
E[a] = sum_j softmax(logits)_j * c_j with c_j the bin centre that token j decodes to (OpenVLA's
de-tokenisation), which is smooth where the greedy argmax is not.

- gradient x input (Shrikumar et al. 2016): |dE/dx * x| summed over colour channels.
- integrated gradients (Sundararajan et al. 2017, Eq. 3): (x - x0) * mean over alpha in (0, 1] of
  dE/dx at x0 + alpha (x - x0), with the grey image x0 = 0 (pixel 127.5 after the processor's
  normalisation), `steps` midpoint samples, absolute value summed over channels.

Maps come back per camera at the model's input resolution, scaled to [0, 1]; `overlay` draws one
over a camera image of any size.
"""

from __future__ import annotations

import numpy as np

from sct_core.envs.base import Observation

METHODS = ("gradient_x_input", "integrated_gradients")


def _expected_action(model, inputs: dict, pixel_values, action_dim: int):
    import torch

    logits = model(pixel_values, inputs["input_ids"], inputs["attention_mask"], inputs.get("proprio"))
    if logits.ndim != 4:
        raise ValueError(
            f"{type(model).__name__}.forward must return (B, chunk, dim, bins) logits for saliency"
        )
    n_bins = logits.shape[-1]
    centres = torch.as_tensor(model.bin_centers, dtype=logits.dtype)
    token_centre = centres[torch.clamp(n_bins - 1 - torch.arange(n_bins), 0, len(centres) - 1)]
    return (logits[:, 0, action_dim].softmax(-1) * token_centre).sum()


def attribute(
    policy, obs: Observation, action_dim: int = 0, method: str = "gradient_x_input", steps: int = 8
):
    """Signed attributions (1, 3 * cameras, S, S) over the model's `pixel_values`, and the camera
    names in channel order."""
    import torch

    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if not 0 <= action_dim < 7:
        raise ValueError(f"action_dim must be in 0..6, got {action_dim}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    image, wrist, proprio = policy.observation_inputs(obs)
    inputs = policy.model_inputs(image, obs.instruction, wrist, proprio)
    x = inputs["pixel_values"].detach()
    model = policy.model
    with torch.enable_grad():
        if method == "gradient_x_input":
            px = x.clone().requires_grad_(True)
            (grad,) = torch.autograd.grad(_expected_action(model, inputs, px, action_dim), px)
            attribution = grad * x
        else:
            total = torch.zeros_like(x)
            for k in range(steps):
                px = (x * (k + 0.5) / steps).requires_grad_(True)
                (grad,) = torch.autograd.grad(_expected_action(model, inputs, px, action_dim), px)
                total += grad
            attribution = x * total / steps
    cameras = [policy.config.camera] + ([policy.config.wrist_camera] if wrist is not None else [])
    return attribution.detach(), cameras


def action_saliency(
    policy, obs: Observation, action_dim: int = 0, method: str = "gradient_x_input", steps: int = 8
) -> dict[str, np.ndarray]:
    """Saliency maps {camera: (S, S) float in [0, 1]} of `policy`'s action dimension `action_dim` on `obs`."""
    attribution, cameras = attribute(policy, obs, action_dim, method, steps)
    maps = {}
    for i, cam in enumerate(cameras):
        m = attribution[0, 3 * i : 3 * i + 3].abs().sum(0).float().cpu().numpy()
        maps[cam] = m / m.max() if m.max() > 0 else m
    return maps


def overlay(image: np.ndarray, saliency: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """`image` (H, W, 3) uint8 with `saliency` (S, S) in [0, 1] resized over it as a heat map."""
    import cv2

    heat = cv2.resize(
        saliency.astype(np.float32), (image.shape[1], image.shape[0]), interpolation=cv2.INTER_CUBIC
    )
    colour = cv2.applyColorMap(np.clip(heat * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1]
    return (image * (1 - alpha) + colour * alpha).astype(np.uint8)
