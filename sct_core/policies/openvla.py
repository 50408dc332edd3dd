"""OpenVLA run in-process: a local checkpoint folder behind the `Policy` protocol.

Loading follows OpenVLA's own recipe (`trust_remote_code=True`, bf16 on a GPU) with two changes for
transformers 5.x, where `AutoModelForVision2Seq` is gone: the model class is resolved from the
checkpoint's `auto_map` with `get_class_from_dynamic_module`, and the image transform is applied
from `preprocessor_config.json` (see `openvla_checkpoint`). Only local files are read, so
`HF_HUB_OFFLINE=1` holds by construction. OpenVLA's own remote code targets transformers 4.40; if it
does not run in this environment, serve the model with OpenVLA's `vla-scripts/deploy.py` in its own
environment and use `RemotePolicy` (docs/own-vla.md). A checkpoint's code runs only if it is the
package's own (the shipped tiny VLA) or the caller passes `trust_remote_code=True`
(`--trust-remote-code`), see `check_remote_code`.

Per step (as `run_libero_eval.py` + `get_vla_action`): JPEG round trip + lanczos resize to 224
(unless the env already did it, see `preprocess_image`), optional 0.9-area centre crop, the
OpenVLA prompt, `predict_action(..., unnorm_key=..., do_sample=False)`, then LIBERO's gripper
convention. `features(obs)` is the mean over patches of
the vision backbone's output, captured during `act` so it costs nothing extra.

OpenVLA-OFT's extensions, read from the model's config when present (the tiny VLA uses them):
`num_images_in_input` > 1 adds the wrist camera, preprocessed the same way and stacked along the
channels of `pixel_values`; `use_proprio` passes `proprio=` (eef pos, eef quat wxyz, gripper
opening; the model normalises it); a `predict_action` that returns a chunk (K, 7) is executed
open-loop for `num_open_loop_steps` steps before the model is asked again.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sct_core.envs.base import Observation, TaskSpec
from sct_core.policies.openvla_checkpoint import (
    WEIGHT_FILES,
    CheckpointError,
    PrismaticTransform,
    check_remote_code,
    inspect_checkpoint,
    resolve_unnorm_key,
)
from sct_core.policies.openvla_conventions import (
    RESIZE_MODES,
    check_action,
    check_image,
    gripper_to_env,
    openvla_prompt,
    preprocess_image,
)

DEVICES = ("auto", "cpu", "cuda")
DTYPES = ("auto", "float32", "bfloat16", "float16")


@dataclass(frozen=True)
class OpenVLAPolicyConfig:
    checkpoint_dir: str  # local folder of an OpenVLA(-shaped) checkpoint
    unnorm_key: str | None = None  # dataset statistics key, e.g. "libero_spatial"; None if only one
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    dtype: str = "auto"  # auto (bf16 on GPU, float32 on CPU) | float32 | bfloat16 | float16
    center_crop: bool = False  # OpenVLA's 0.9-area centre crop (for checkpoints trained with it)
    camera: str = "agentview"  # which Observation image the model sees
    resize: str = "auto"  # OpenVLA's JPEG + lanczos step: auto (if not 224 yet) | always | never
    wrist_camera: str = "wrist"  # second image, for checkpoints with num_images_in_input > 1 (OFT)
    trust_remote_code: bool = False  # run checkpoint code that is not the package's own

    def __post_init__(self):
        if not isinstance(self.checkpoint_dir, (str, Path)) or not str(self.checkpoint_dir):
            raise ValueError(f"checkpoint_dir must be a folder path, got {self.checkpoint_dir!r}")
        if self.device not in DEVICES and not str(self.device).startswith("cuda:"):
            raise ValueError(f"device must be one of {', '.join(DEVICES)} or cuda:N, got {self.device!r}")
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, got {self.dtype!r}")
        if self.resize not in RESIZE_MODES:
            raise ValueError(f"resize must be one of {', '.join(RESIZE_MODES)}, got {self.resize!r}")
        if self.unnorm_key is not None and not isinstance(self.unnorm_key, str):
            raise ValueError(f"unnorm_key must be a string or None, got {self.unnorm_key!r}")


def _pick_device(requested: str):
    import torch

    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if requested.startswith("cuda"):
        if not torch.cuda.is_available():
            raise RuntimeError(
                f"device={requested!r} was requested but torch sees no CUDA GPU (torch {torch.__version__}, "
                f"built for CUDA {torch.version.cuda}); use device='cpu' or 'auto'"
            )
        index = int(requested.split(":", 1)[1]) if ":" in requested else 0
        if index >= torch.cuda.device_count():
            raise RuntimeError(f"device={requested!r}: only {torch.cuda.device_count()} CUDA device(s) exist")
    return torch.device(requested)


def _pick_dtype(requested: str, device):
    import torch

    if requested == "auto":
        return torch.bfloat16 if device.type == "cuda" else torch.float32
    return getattr(torch, requested)


class OpenVLAPolicy:
    """OpenVLA (or any checkpoint with its `predict_action` interface) as a `Policy`."""

    name = "openvla"

    def __init__(
        self,
        checkpoint_dir: str | Path,
        unnorm_key: str | None = None,
        device: str = "auto",
        dtype: str = "auto",
        center_crop: bool = False,
        camera: str = "agentview",
        resize: str = "auto",
        wrist_camera: str = "wrist",
        trust_remote_code: bool = False,
    ):
        self.config = OpenVLAPolicyConfig(
            str(checkpoint_dir),
            unnorm_key,
            device,
            dtype,
            center_crop,
            camera,
            resize,
            wrist_camera,
            trust_remote_code,
        )
        info = inspect_checkpoint(self.config.checkpoint_dir)  # file checks before any heavy import
        self.norm_stats = info.norm_stats
        self.unnorm_key = resolve_unnorm_key(info.norm_stats, unnorm_key)
        self.transform = PrismaticTransform.from_preprocessor(info.preprocessor)
        self.device = _pick_device(self.config.device)
        self.dtype = _pick_dtype(self.config.dtype, self.device)
        self.model, self.tokenizer = _load(info, self.device, self.dtype, self.config.trust_remote_code)
        model_cfg = self.model.config
        self.num_images = int(getattr(model_cfg, "num_images_in_input", 1))
        self.use_proprio = bool(getattr(model_cfg, "use_proprio", False))
        self.open_loop_steps = int(getattr(model_cfg, "num_open_loop_steps", 1))
        self._queue: list[np.ndarray] = []  # the rest of the current action chunk (env convention)
        self._patches = None  # last vision-backbone output, set by a forward hook
        # (observation, features) of the last act: holding the object itself makes `is` a safe key
        self._feature_cache: tuple[Observation, np.ndarray] | None = None
        backbone = getattr(self.model, "vision_backbone", None)
        if backbone is not None:
            backbone.register_forward_hook(self._capture_patches)
        self._backbone = backbone

    # --- Policy protocol ---------------------------------------------------------------------
    def reset(self, task: TaskSpec, seed: int) -> None:
        # OpenVLA decodes greedily: nothing to reset but the cache and an unfinished action chunk
        self._feature_cache = None
        self._queue = []

    def act(self, obs: Observation) -> np.ndarray:
        if not self._queue:
            image, wrist, proprio = self.observation_inputs(obs)
            self._patches = None
            chunk = self.predict_chunk(image, obs.instruction, wrist_image=wrist, proprio=proprio)
            if self._patches is not None:
                self._feature_cache = (obs, self._pool(self._patches))
            self._queue = [gripper_to_env(a) for a in chunk[: max(1, self.open_loop_steps)]]
        return self._queue.pop(0)

    def get_state(self) -> dict:
        """For forks: the rest of the queued action chunk and the feature cache (decoding is
        greedy, so nothing else shapes the next actions)."""
        return {"queue": [a.copy() for a in self._queue], "feature_cache": self._feature_cache}

    def set_state(self, state: dict) -> None:
        self._queue = [np.array(a, copy=True) for a in state["queue"]]
        self._feature_cache = state["feature_cache"]

    def features(self, obs: Observation) -> np.ndarray:
        """Mean-pooled vision-backbone patch features (F,) of the preprocessed camera image."""
        if self._feature_cache is None or self._feature_cache[0] is not obs:
            self._feature_cache = (obs, self._image_features(self._preprocess(obs)))
        return self._feature_cache[1]

    def cached_features(self, obs: Observation) -> np.ndarray | None:
        """`features(obs)` if at hand without a model call (the last act's, taken inside its
        forward), else None: then `features(obs)` runs the backbone on `obs`, now or later alike."""
        cache = self._feature_cache
        return cache[1] if cache is not None and cache[0] is obs else None

    @property
    def feature_dim(self) -> int:
        """Size F of `features(obs)` (read by `sct_core.features.PolicyFeatures`)."""
        embed_dim = getattr(self._backbone, "embed_dim", None)
        if embed_dim:
            return int(embed_dim)
        return self._image_features(np.zeros((224, 224, 3), np.uint8)).shape[0]

    # --- the model call, shared with `vla-sct serve-policy` -----------------------------------
    def predict_raw(
        self,
        image: np.ndarray,
        instruction: str,
        unnorm_key: str | None = None,
        wrist_image: np.ndarray | None = None,
        proprio: np.ndarray | None = None,
    ) -> np.ndarray:
        """`predict_action` on an already preprocessed image: OpenVLA's raw (7,) action, gripper in
        the dataset convention (what OpenVLA's deploy.py server answers); of a chunk, its first."""
        return self.predict_chunk(image, instruction, unnorm_key, wrist_image, proprio)[0]

    def predict_chunk(
        self,
        image: np.ndarray,
        instruction: str,
        unnorm_key: str | None = None,
        wrist_image: np.ndarray | None = None,
        proprio: np.ndarray | None = None,
    ) -> np.ndarray:
        """As `predict_raw`, all actions the model returns: (K, 7), K = 1 for OpenVLA itself. The
        OFT inputs `wrist_image` and `proprio` are passed only when given."""
        import torch

        key = self.unnorm_key if unnorm_key is None else resolve_unnorm_key(self.norm_stats, unnorm_key)
        inputs = self.model_inputs(image, instruction, wrist_image, proprio)
        with torch.inference_mode():
            raw = self.model.predict_action(**inputs, unnorm_key=key, do_sample=False)
        raw = np.asarray(raw, dtype=np.float64)
        chunk = raw if raw.ndim == 2 else raw[None]
        return np.stack([check_action(a, "predict_action output") for a in chunk])

    def observation_inputs(self, obs: Observation) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """(image, wrist image or None, proprio or None) of `obs`, preprocessed as the model wants."""
        wrist = self._preprocess(obs, self.config.wrist_camera) if self.num_images > 1 else None
        proprio = np.r_[obs.eef_pos, obs.eef_quat, obs.gripper] if self.use_proprio else None
        return self._preprocess(obs), wrist, proprio

    def model_inputs(
        self,
        image: np.ndarray,
        instruction: str,
        wrist_image: np.ndarray | None = None,
        proprio: np.ndarray | None = None,
    ) -> dict:
        """The tensors `predict_action` takes (besides unnorm_key): input_ids, attention_mask,
        pixel_values (a wrist image stacked on the channels, as OFT) and proprio when given."""
        import torch

        tokens = self.tokenizer(openvla_prompt(instruction), return_tensors="pt")
        pixel_values = self._pixel_values(check_image(image))
        if wrist_image is not None:
            wrist = self._pixel_values(check_image(wrist_image, "wrist_image"))
            pixel_values = torch.cat([pixel_values, wrist], dim=1)
        inputs = {
            "input_ids": tokens["input_ids"].to(self.device),
            "attention_mask": tokens["attention_mask"].to(self.device),
            "pixel_values": pixel_values,
        }
        if proprio is not None:
            inputs["proprio"] = torch.as_tensor(np.asarray(proprio, np.float32))[None].to(self.device)
        return inputs

    # --- helpers ------------------------------------------------------------------------------
    def _pixel_values(self, image: np.ndarray):
        import torch

        return torch.from_numpy(self.transform(image))[None].to(self.device, self.dtype)

    def _preprocess(self, obs: Observation, camera: str | None = None) -> np.ndarray:
        camera = camera or self.config.camera
        if camera not in obs.images:
            raise ValueError(f"observation has no {camera!r} image (has {sorted(obs.images)})")
        return preprocess_image(obs.images[camera], self.config.center_crop, self.config.resize)

    def _image_features(self, image: np.ndarray) -> np.ndarray:
        if self._backbone is None:
            raise AttributeError(f"{type(self.model).__name__} has no vision_backbone to take features from")
        import torch

        with torch.inference_mode():
            return self._pool(self._backbone(self._pixel_values(image)))

    def _capture_patches(self, module, inputs, output) -> None:
        self._patches = output

    @staticmethod
    def _pool(patches) -> np.ndarray:
        return patches.float().mean(dim=1)[0].cpu().numpy().astype(np.float64)


def _load(info, device, dtype, trusted: bool = False):
    """Resolve the remote-code model class from `auto_map` and load model + tokenizer from disk
    (the code only once `check_remote_code` allows it; a damaged weights file is a `CheckpointError`).
    The package's own tiny VLA loads without transformers (`tinyvla.fast_load`, the same numbers)."""
    from sct_core.policies.tinyvla import fast_load

    path = str(info.path)
    check_remote_code(info.path, trusted)
    own = fast_load.load(info, device, dtype)
    if own is not None:
        return own
    import transformers
    from transformers import AutoTokenizer
    from transformers.dynamic_module_utils import get_class_from_dynamic_module

    model_cls = get_class_from_dynamic_module(info.model_ref, path, local_files_only=True)
    if not hasattr(model_cls, "predict_action"):
        raise CheckpointError(
            f"{model_cls.__name__} (from {info.model_ref}) has no predict_action: not OpenVLA-like"
        )
    # transformers renamed `torch_dtype` to `dtype` in 4.56
    major, minor = (int(p) for p in transformers.__version__.split(".")[:2])
    dtype_kw = {"dtype": dtype} if (major, minor) >= (4, 56) else {"torch_dtype": dtype}
    try:
        model = model_cls.from_pretrained(
            path, trust_remote_code=True, local_files_only=True, use_safetensors=True, **dtype_kw
        )  # safetensors only: a pickled .bin beside it is never read
    except Exception as exc:  # noqa: BLE001 - safetensors, torch and transformers each raise their own
        weights = next(info.path / n for n in WEIGHT_FILES if (info.path / n).is_file())
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise CheckpointError(f"cannot load {weights}: {type(exc).__name__}: {reason}") from None
    model.norm_stats = info.norm_stats  # dataset_statistics.json wins, as in OpenVLA's eval
    model = model.to(device).eval()
    tokenizer = AutoTokenizer.from_pretrained(path, trust_remote_code=True, local_files_only=True)
    return model, tokenizer
