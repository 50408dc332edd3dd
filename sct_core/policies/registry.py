"""The policy registry: every `--policy` choice, its builder and what it can do, in one place.

A new policy is one module with a builder function `build(action_spec, env, kwargs) -> Policy`
plus one entry here; the command-line choices (`PolicySpec`), the checks (a URL or a checkpoint
needed), `serve-policy` and the cameras a run renders all read the entry. Builders are imported
lazily, so naming a policy costs nothing until it is built.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class PolicyEntry:
    builder: str  # "module:function", imported on first use
    help: str  # one line for `--help`
    needs_url: bool = False  # talks to a server (`--url`, checked to answer before a run)
    needs_checkpoint: bool = False  # `--checkpoint` is required
    remote_code: bool = False  # a transformers checkpoint: `--trust-remote-code` applies
    serves: Literal["stateful", "model", None] = None  # how serve-policy serves it (None: cannot)
    wrist_camera: bool = False  # reads the wrist camera too
    chunked: bool = False  # predicts action chunks, executed open-loop between queries
    replan_steps: int | None = None  # a chunked client's default --replan-steps (None: whole chunk)
    per_suite: bool = False  # without --checkpoint it builds the suite's shipped one (gets suite=)
    # on LIBERO, the default --image-size: the render this policy's client resizes itself (openpi's
    # LIBERO example renders at 256 and pads to 224; None: 224, after OpenVLA's JPEG + lanczos step)
    libero_image_size: int | None = None


POLICIES: dict[str, PolicyEntry] = {
    "scripted": PolicyEntry(
        "sct_core.policies.factory:build_scripted",
        "the privileged stand-in (presets: --preset)",
        serves="stateful",
    ),
    "tinyvla": PolicyEntry(
        "sct_core.policies.factory:build_tinyvla",
        "the small learned VLA in models/ (or --checkpoint)",
        remote_code=True,
        serves="model",
        wrist_camera=True,
        chunked=True,
        per_suite=True,
    ),
    "openvla": PolicyEntry(
        "sct_core.policies.factory:build_openvla",
        "a local OpenVLA(-shaped) checkpoint",
        needs_checkpoint=True,
        remote_code=True,
        serves="model",
    ),
    "remote": PolicyEntry(
        "sct_core.policies.factory:build_remote",
        "a server speaking OpenVLA's POST /act",
        needs_url=True,
    ),
    "openpi": PolicyEntry(
        "sct_core.policies.openpi:build_openpi",
        "a server speaking openpi's websocket protocol (--url ws://HOST:PORT)",
        needs_url=True,
        wrist_camera=True,
        chunked=True,
        replan_steps=5,  # openpi's LIBERO example
        libero_image_size=256,
    ),
    "remote-oft": PolicyEntry(
        "sct_core.policies.oft:build_oft",
        "a server speaking OpenVLA-OFT's POST /act (--url http://HOST:8777)",
        needs_url=True,
        wrist_camera=True,
        chunked=True,
    ),
}
POLICY_NAMES = tuple(POLICIES)
PolicyName = Literal[POLICY_NAMES]  # the command-line choices, from the registry


def policy_entry(name: str) -> PolicyEntry:
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(POLICY_NAMES)}")
    return POLICIES[name]


def policy_builder(name: str):
    module, function = policy_entry(name).builder.split(":")
    return getattr(importlib.import_module(module), function)


def policy_help() -> str:
    """`scripted: the privileged stand-in; ...`: the choices in one line each."""
    return "; ".join(f"{name}: {entry.help}" for name, entry in POLICIES.items())
