"""The tiny VLA's network in torch alone (no transformers): layers, forward, OpenVLA's decoding.

`TinyVLAMixin` holds everything the model does; two classes put it on a module:
`modeling_tinyvla.TinyVLAForActionPrediction` (a transformers `PreTrainedModel`, what
`AutoModel.from_pretrained` and training use) and `TinyVLANetwork` (a plain `nn.Module`, what
`sct_core.policies.tinyvla.fast_load` builds so a run does not import transformers, ~3 s).
Same layers, same parameter names, same weights file. Shipped beside the weights as remote code
(imported by `modeling_tinyvla.py`), so it imports only torch and numpy.
See `modeling_tinyvla.py` for the architecture and the action tokens.
"""

import numpy as np
import torch
from torch import nn

# config.json fields the network reads (the fast loader requires every one of them)
CONFIG_FIELDS = (
    "norm_stats", "n_action_bins", "text_vocab_size", "pad_token_id", "image_size", "num_images_in_input",
    "use_proprio", "proprio_dim", "action_dim", "num_actions_chunk", "num_open_loop_steps",
    "conv_channels", "num_keypoints", "text_dim", "hidden_size", "head_dim",
)  # fmt: skip


class ConvTrunk(nn.Module):
    """Normalised (B, 3, S, S) -> patch features (B, (S/4)^2, C)."""

    def __init__(self, channels):
        super().__init__()
        c1, c2, c3 = channels
        self.net = nn.Sequential(  # no normalisation layers: GroupNorm cost 50 % of a CPU step
            nn.Conv2d(3, c1, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(c2, c3, 3, padding=1),
            nn.ReLU(),
        )
        self.embed_dim = c3

    def forward(self, pixel_values):
        return self.net(pixel_values).flatten(2).transpose(1, 2)


class SpatialSoftmax(nn.Module):
    """(B, C, H, W) -> (B, 2K) expected image coordinates of K learned keypoint maps."""

    def __init__(self, channels, num_keypoints):
        super().__init__()
        self.keypoints = nn.Conv2d(channels, num_keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, fmap):
        _, _, h, w = fmap.shape
        attn = (self.keypoints(fmap).flatten(2) / self.log_temperature.exp()).softmax(-1)
        ys, xs = torch.meshgrid(
            torch.linspace(-1, 1, h, device=fmap.device),
            torch.linspace(-1, 1, w, device=fmap.device),
            indexing="ij",
        )
        grid = torch.stack([xs.flatten(), ys.flatten()], -1)  # (HW, 2)
        return (attn @ grid).flatten(1)


class TinyVLAMixin:
    """The model's layers and computations over `self.config` (see the module docstring)."""

    def _build_layers(self, c):
        """The layers, named as the checkpoints' weights are."""
        self.vision_backbone = ConvTrunk(c.conv_channels)
        self.wrist_backbone = ConvTrunk(c.conv_channels) if c.num_images_in_input > 1 else None
        dim = c.conv_channels[-1]
        self.embed_tokens = nn.Embedding(c.text_vocab_size, c.text_dim, padding_idx=c.pad_token_id)
        self.film = nn.Linear(c.text_dim, 2 * dim)
        self.keypoints = SpatialSoftmax(dim, c.num_keypoints)
        self.wrist_keypoints = (
            SpatialSoftmax(dim, c.num_keypoints) if self.wrist_backbone is not None else None
        )
        per_image = 2 * c.num_keypoints + dim
        flags = (self.wrist_backbone is not None) + bool(c.use_proprio)  # one "present" flag each
        width = (
            per_image * c.num_images_in_input + c.text_dim + (c.proprio_dim if c.use_proprio else 0) + flags
        )
        self.trunk = nn.Sequential(
            nn.Linear(width, c.hidden_size),
            nn.LayerNorm(c.hidden_size),
            nn.ReLU(),
            nn.Linear(c.hidden_size, c.hidden_size),
            nn.ReLU(),
        )
        slots = c.num_actions_chunk * c.action_dim
        self.head = nn.Linear(c.hidden_size, slots * c.head_dim)
        self.token_head = nn.Linear(c.head_dim, c.n_action_bins)
        self.slot_bias = nn.Parameter(torch.zeros(slots, c.n_action_bins))
        self.norm_stats = c.norm_stats
        bins = np.linspace(-1, 1, c.n_action_bins)
        self.bin_centers = (bins[:-1] + bins[1:]) / 2.0

    # --- features ------------------------------------------------------------------------------
    def _text(self, input_ids, attention_mask):
        if attention_mask is None:
            attention_mask = (input_ids != self.config.pad_token_id).long()
        ids = input_ids.clamp(0, self.config.text_vocab_size - 1)  # action tokens never enter here
        mask = attention_mask[..., None].to(self.embed_tokens.weight.dtype)
        return (self.embed_tokens(ids) * mask).sum(1) / mask.sum(1).clamp(min=1.0)

    @staticmethod
    def _image(patches, pool, gamma_beta=None):
        b, n, d = patches.shape
        side = int(round(n**0.5))
        fmap = patches.transpose(1, 2).reshape(b, d, side, side)
        if gamma_beta is not None:
            gamma, beta = gamma_beta.chunk(2, dim=-1)
            fmap = fmap * (1 + gamma[..., None, None]) + beta[..., None, None]
        return torch.cat([pool(fmap), fmap.mean((2, 3))], dim=-1)

    def normalize_proprio(self, proprio, unnorm_key=None):
        stats = self.norm_stats[self._check_unnorm_key(unnorm_key)]["proprio"]
        low = torch.as_tensor(stats["q01"], dtype=proprio.dtype, device=proprio.device)
        high = torch.as_tensor(stats["q99"], dtype=proprio.dtype, device=proprio.device)
        return (2 * (proprio - low) / (high - low).clamp(min=1e-8) - 1).clamp(-1, 1)

    def forward(self, pixel_values, input_ids, attention_mask=None, proprio=None, unnorm_key=None, keep=None):
        """Action-token logits (B, num_actions_chunk, action_dim, n_action_bins); logit j is the
        token `vocab_size - n_action_bins + j`. `pixel_values` (B, 3 * images, S, S) normalised to
        [-1, 1], agentview first (a wrist image, if any, in channels 3:6); `proprio` raw
        (B, proprio_dim) or None; `keep` (B, 2) optional 0/1 flags (training's modality dropout)
        that blank the wrist image and the proprio per sample."""
        c = self.config
        b = pixel_values.shape[0]
        text = self._text(input_ids, attention_mask)
        ones = torch.ones(b, 1, dtype=text.dtype, device=text.device)
        parts = [
            self._image(self.vision_backbone(pixel_values[:, :3]), self.keypoints, self.film(text)),
            text,
        ]
        flags = []
        if self.wrist_backbone is not None:
            have = ones if pixel_values.shape[1] >= 6 else torch.zeros_like(ones)
            if pixel_values.shape[1] >= 6:
                wrist = self._image(self.wrist_backbone(pixel_values[:, 3:6]), self.wrist_keypoints)
            else:
                wrist = torch.zeros(
                    b, 2 * c.num_keypoints + c.conv_channels[-1], dtype=text.dtype, device=text.device
                )
            if keep is not None:
                have = have * keep[:, :1]
            parts.append(wrist * have)
            flags.append(have)
        if c.use_proprio:
            have = ones if proprio is not None else torch.zeros_like(ones)
            state = (
                self.normalize_proprio(proprio.to(text.dtype), unnorm_key)
                if proprio is not None
                else torch.zeros(b, c.proprio_dim, dtype=text.dtype, device=text.device)
            )
            if keep is not None:
                have = have * keep[:, 1:2]
            parts.append(state * have)
            flags.append(have)
        hidden = self.trunk(torch.cat(parts + flags, dim=-1))
        slots = self.head(hidden).view(b, -1, c.head_dim)
        logits = self.token_head(slots) + self.slot_bias
        return logits.view(b, c.num_actions_chunk, c.action_dim, c.n_action_bins)

    # --- OpenVLA's interface -------------------------------------------------------------------
    def predict_action(
        self,
        input_ids=None,
        unnorm_key=None,
        pixel_values=None,
        attention_mask=None,
        proprio=None,
        do_sample=False,
        **kwargs,
    ):
        """Greedy action chunk (num_actions_chunk, action_dim), un-normalised, for one observation."""
        if do_sample:
            raise NotImplementedError("the tiny VLA decodes greedily only")
        if proprio is not None and not torch.is_tensor(proprio):
            proprio = torch.as_tensor(np.asarray(proprio, np.float32)).reshape(1, -1)
        with torch.no_grad():
            logits = self.forward(pixel_values, input_ids, attention_mask, proprio, unnorm_key)
        vocab = self.config.vocab_size
        token_ids = (vocab - self.config.n_action_bins + logits[0].argmax(-1)).cpu().numpy()
        return self.decode_action_tokens(token_ids, unnorm_key)

    def decode_action_tokens(self, token_ids, unnorm_key=None):
        """OpenVLA's de-tokenisation of action token ids (..., action_dim) into actions."""
        stats = self.get_action_stats(unnorm_key)
        discretized = np.clip(
            self.config.vocab_size - np.asarray(token_ids) - 1, 0, self.bin_centers.shape[0] - 1
        )
        normalized = self.bin_centers[discretized]
        mask = np.asarray(stats.get("mask", np.ones_like(stats["q01"], dtype=bool)))
        high, low = np.asarray(stats["q99"]), np.asarray(stats["q01"])
        return np.where(mask, 0.5 * (normalized + 1) * (high - low) + low, normalized)

    def _check_unnorm_key(self, unnorm_key):
        if unnorm_key is None:
            if len(self.norm_stats) != 1:
                raise ValueError(f"pass an unnorm_key, one of {sorted(self.norm_stats)}")
            return next(iter(self.norm_stats))
        if unnorm_key not in self.norm_stats:
            raise ValueError(f"unknown unnorm_key {unnorm_key!r}, choose from {sorted(self.norm_stats)}")
        return unnorm_key

    def get_action_stats(self, unnorm_key=None):
        return self.norm_stats[self._check_unnorm_key(unnorm_key)]["action"]

    def get_action_dim(self, unnorm_key=None):
        return len(self.get_action_stats(unnorm_key)["q01"])


class TinyVLAConfigValues:
    """The config fields of a checkpoint's config.json as attributes (`TinyVLAConfig` without
    transformers); `vocab_size` as `TinyVLAConfig.vocab_size`."""

    def __init__(self, values: dict):
        self.__dict__.update({k: values[k] for k in CONFIG_FIELDS})

    @property
    def vocab_size(self):
        return self.text_vocab_size + self.n_action_bins


class TinyVLANetwork(TinyVLAMixin, nn.Module):
    """The tiny VLA as a plain `nn.Module` (weights loaded with `load_state_dict`)."""

    def __init__(self, config):
        super().__init__()
        self.config = config
        self._build_layers(config)
