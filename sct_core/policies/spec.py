"""`PolicySpec`: which policy acts and its options, the policy part of every command's flags
(`--policy`, `--url`, `--checkpoint`, `--unnorm-key`, ...), turned into `make_policy` arguments."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from sct_core.policies.action_queue import check_prefetch
from sct_core.policies.registry import (
    POLICIES,
    POLICY_NAMES,
    PolicyEntry,
    PolicyName,
    policy_entry,
    policy_help,
)


@dataclass(frozen=True)
class PolicySpec:
    """Which policy acts, and its options (`--policy`, `--url`, `--checkpoint`, ...)."""

    name: Annotated[PolicyName, tyro.conf.arg(name="policy", help=policy_help())] = "scripted"
    url: str | None = None
    """Server URL of a --policy that talks to a server (remote: http://127.0.0.1:8000; openpi: ws://127.0.0.1:8000)."""
    checkpoint: Path | None = None
    """Checkpoint folder for --policy openvla (required) or tinyvla (default: models/tinyvla-<suite>)."""
    unnorm_key: str | None = None
    """Action un-normalisation key (e.g. libero_spatial) for openvla / tinyvla / remote."""
    center_crop: bool = False
    """OpenVLA's 0.9-area centre crop (LIBERO fine-tunes were trained with crop augmentation)."""
    preset: Literal["default", "expert", "decoupled", "open-loop"] = "default"
    """--policy scripted: the stand-in's preset (default: seeded grasp errors; expert: none; test
    subjects, not VLAs: decoupled, grasp offset independent of the early jerk; open-loop, no
    feedback on the way to the grasp point, so a displacement of the hand is kept)."""
    device: str = "auto"
    """openvla / tinyvla: auto (cuda if available, else cpu) | cpu | cuda | cuda:N."""
    dtype: str = "auto"
    """openvla / tinyvla: auto (bf16 on a GPU, float32 on the CPU) | float32 | bfloat16 | float16."""
    trust_remote_code: bool = False
    """openvla / tinyvla: run the checkpoint's own Python code (needed unless it is the package's
    shipped tiny VLA code; as transformers' trust_remote_code, only for checkpoints you trust)."""
    replan_steps: int | None = None
    """openpi / remote-oft: actions of each answered chunk executed before the server is asked again
    (default: openpi 5, as its LIBERO example; remote-oft the whole chunk, as OFT's LIBERO eval)."""
    prefetch_steps: int = 0
    """openpi / remote-oft: send the next request this many steps before a chunk's executed part
    ends, so the server answers while the physics runs them; the policy then acts on an observation
    up to N+1 steps old (a change of the method, off by default; docs/policies.md)."""
    policy_args: tuple[str, ...] = ()
    """Further policy options as name=value (e.g. timeout_s=10 deadline_s=60 for remote)."""

    def __post_init__(self) -> None:
        if self.name not in POLICY_NAMES:
            raise ValueError(f"--policy must be one of {', '.join(POLICY_NAMES)}, got {self.name!r}")
        entry = self.entry
        if entry.needs_url and not self.url:
            raise ValueError(f"--policy {self.name} needs --url (the policy server)")
        if entry.needs_checkpoint and self.checkpoint is None:
            raise ValueError(f"--policy {self.name} needs --checkpoint (a local checkpoint folder)")
        if self.trust_remote_code and not entry.remote_code:
            with_code = " or ".join(n for n, e in POLICIES.items() if e.remote_code)
            raise ValueError(f"--trust-remote-code is for --policy {with_code}, not {self.name}")
        if self.replan_steps is not None:
            if not (entry.needs_url and entry.chunked):
                chunked = " or ".join(n for n, e in POLICIES.items() if e.needs_url and e.chunked)
                raise ValueError(f"--replan-steps is for --policy {chunked}, not {self.name}")
            if self.replan_steps < 1:
                raise ValueError(f"--replan-steps must be >= 1, got {self.replan_steps}")
        if self.prefetch_steps:
            if not (entry.needs_url and entry.chunked):
                chunked = " or ".join(n for n, e in POLICIES.items() if e.needs_url and e.chunked)
                raise ValueError(f"--prefetch-steps is for --policy {chunked}, not {self.name}")
            check_prefetch(self.prefetch_steps, self.replan_steps or entry.replan_steps)
        for arg in self.policy_args:
            if "=" not in arg:
                raise ValueError(f"--policy-args entries must be name=value, got {arg!r}")

    @property
    def entry(self) -> PolicyEntry:
        """What the registry says this policy needs and can do."""
        return policy_entry(self.name)

    def kwargs(self, suite: str) -> dict:
        """Arguments for `make_policy`: only what is set, so a stray flag is an error there."""
        kw: dict = {"url": self.url, "unnorm_key": self.unnorm_key}
        kw["checkpoint_dir"] = None if self.checkpoint is None else str(self.checkpoint)
        if self.center_crop:
            kw["center_crop"] = True
        if self.preset != "default":
            kw["preset"] = self.preset
        for name in ("device", "dtype"):
            if getattr(self, name) != "auto":
                kw[name] = getattr(self, name)
        if self.trust_remote_code:
            kw["trust_remote_code"] = True
        if self.entry.per_suite:
            kw["suite"] = suite
        if self.replan_steps is not None:
            kw["replan_steps"] = self.replan_steps
        if self.prefetch_steps:
            kw["prefetch_steps"] = self.prefetch_steps
        kw.update(arg.split("=", 1) for arg in self.policy_args)
        return kw
