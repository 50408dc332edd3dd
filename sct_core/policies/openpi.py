"""A `Policy` that asks a server speaking openpi's websocket protocol (`--policy openpi --url ws://...`).

Works with openpi's own `scripts/serve_policy.py` (π0, π0-FAST, π0.5) and with `vla-sct
serve-policy --protocol openpi`. The wire format is openpi's (Physical-Intelligence/openpi,
`packages/openpi-client/src/openpi_client/websocket_client_policy.py` and `msgpack_numpy.py`,
`src/openpi/serving/websocket_policy_server.py`): one websocket; on connect the server sends its
metadata (a msgpack map); then each request is one binary msgpack frame (the observation map) and
each answer one map with `actions` (H, 7) and `server_timing`. A server-side failure arrives as a
*text* frame (the traceback), then the server closes with 1011: its last line is the error here.
Arrays travel as openpi's msgpack-numpy maps (`pack_array` / `unpack_array`, copied from openpi).

What is sent, as openpi's LIBERO example (`examples/libero/main.py`): `observation/image` and
`observation/wrist_image` (uint8: LIBERO's 256x256 render rotated 180°, then `resize_with_pad` to
224, PIL bilinear, as `openpi_client.image_tools`), `observation/state` (float32 (8,): eef
position, the eef quaternion's axis-angle as robosuite's `quat2axisangle`, the two Panda finger
joint positions) and `prompt` (the instruction). Our LIBERO env renders the rotated orientation
itself (`sct_core.envs.libero_render`), and for this policy at 256 by default (its registry entry's
`libero_image_size`), where the env adds no resize of its own: the padding resize here is the only
one, as in openpi's example (at another `--image-size` the env's OpenVLA resize comes first).
Actions: openpi's LIBERO policies answer LIBERO's OSC delta actions, which the example
sends straight to `env.step`: our convention (gripper -1 open, +1 close), so no gripper mapping
(unlike OpenVLA's, see `remote.py`). The first `replan_steps` actions of a chunk are executed, then
the server is asked again.

Forks: the queued actions are part of the snapshot (`action_queue`): a restored or forked episode
executes the rest of the chunk the server chose before the fork, never one fetched later for
another branch, and asks the server again from its own observation when they run out
(`requery_on_restore=true`: at the fork step itself). `prefetch_steps` (off by default) overlaps
the next request with the physics of a chunk's last actions (`action_queue`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from urllib.parse import urlsplit

import msgpack
import numpy as np
from PIL import Image

from sct_core.envs.base import ACTION_DIM, ActionSpec, Observation, TaskSpec
from sct_core.policies.action_queue import ActionQueue, check_prefetch
from sct_core.policies.http_transport import RemotePolicyError
from sct_core.policies.libero_state import PANDA_FINGER_HALF_RANGE, libero_state, quat2axisangle

__all__ = ["PANDA_FINGER_HALF_RANGE", "OpenpiError", "OpenpiPolicy", "quat2axisangle", "resize_with_pad"]
ROLES = ("image", "wrist_image", "state", "prompt")
DEFAULT_KEYS = {
    "image": "observation/image",
    "wrist_image": "observation/wrist_image",
    "state": "observation/state",
    "prompt": "prompt",
}


# --- openpi's msgpack_numpy, exactly (openpi_client/msgpack_numpy.py) ---------------------------
def pack_array(obj):
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"Unsupported dtype: {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def unpack_array(obj):
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


packb = functools.partial(msgpack.packb, default=pack_array)
unpackb = functools.partial(msgpack.unpackb, object_hook=unpack_array)


# --- openpi's LIBERO preprocessing --------------------------------------------------------------
def resize_with_pad(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """openpi_client.image_tools.resize_with_pad for one uint8 HxWx3 image: keep the aspect ratio
    (PIL bilinear), centre on zeros; an image of the right size is returned as is."""
    if image.shape[:2] == (height, width):
        return image
    pil = Image.fromarray(image)
    ratio = max(pil.width / width, pil.height / height)
    resized = pil.resize((int(pil.width / ratio), int(pil.height / ratio)), resample=Image.BILINEAR)
    canvas = Image.new(resized.mode, (width, height), 0)
    canvas.paste(
        resized, (max(0, int((width - resized.width) / 2)), max(0, int((height - resized.height) / 2)))
    )
    return np.asarray(canvas)


def openpi_state(obs: Observation) -> np.ndarray:
    """(8,) float32 `libero_state`: what openpi's LIBERO example sends as `observation/state`."""
    return libero_state(obs).astype(np.float32)


def parse_obs_keys(spec: str) -> dict[str, str]:
    """`image:observation/image,prompt:prompt` -> {role: key}, over the defaults; an empty key
    (`wrist_image:`) leaves that field out."""
    keys = dict(DEFAULT_KEYS)
    for item in filter(None, (p.strip() for p in spec.split(","))):
        role, sep, key = item.partition(":")
        if not sep or role not in ROLES:
            raise ValueError(
                f"obs_keys entries must be ROLE:KEY with ROLE in {', '.join(ROLES)}, got {item!r}"
            )
        keys[role] = key
    return {role: key for role, key in keys.items() if key}


@dataclass(frozen=True)
class OpenpiPolicyConfig:
    url: str  # ws://HOST:PORT of the policy server
    replan_steps: int = 5  # actions of each chunk executed before asking again (openpi's LIBERO: 5)
    resize_size: int = 224  # images are resized with padding to this square
    camera: str = "agentview"
    wrist_camera: str = "wrist"
    obs_keys: str = ""  # ROLE:KEY,... over the openpi LIBERO keys (roles: image, wrist_image, state, prompt)
    timeout_s: float = 30.0  # connect (incl. the metadata frame) and each answer
    max_message_mb: float = 16.0  # a larger frame from the server closes the connection: an error
    requery_on_restore: bool = False  # a restored episode drops its queued actions: asks at once
    prefetch_steps: int = 0  # ask this many steps before a chunk ends (`action_queue`); 0: wait

    def __post_init__(self):
        parts = urlsplit(self.url) if isinstance(self.url, str) else None
        if parts is None or parts.scheme not in ("ws", "wss") or not parts.hostname:
            raise ValueError(f"url must look like ws://HOST:PORT, got {self.url!r}")
        if not (isinstance(self.replan_steps, int) and self.replan_steps >= 1):
            raise ValueError(f"replan_steps must be an integer >= 1, got {self.replan_steps!r}")
        if not (isinstance(self.resize_size, int) and self.resize_size >= 1):
            raise ValueError(f"resize_size must be a positive integer, got {self.resize_size!r}")
        for name in ("timeout_s", "max_message_mb"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        parse_obs_keys(self.obs_keys)
        check_prefetch(self.prefetch_steps, self.replan_steps)


class OpenpiPolicy:
    name = "openpi"

    def __init__(self, url: str, action_spec: ActionSpec | None = None, **kwargs):
        self.config = OpenpiPolicyConfig(url, **kwargs)
        self.action_spec = action_spec
        self.keys = parse_obs_keys(self.config.obs_keys)
        self.server_metadata: dict | None = None
        self.server_timing: dict | None = None  # of the last answer
        self._ws = None
        cfg = self.config
        self._queue = ActionQueue(cfg.requery_on_restore, cfg.replan_steps, cfg.prefetch_steps)

    # --- Policy ---------------------------------------------------------------------------------
    def reset(self, task: TaskSpec, seed: int) -> None:
        self._queue.clear()
        if self._ws is None:
            self._connect()

    def act(self, obs: Observation) -> np.ndarray:
        return self._queue.next(lambda: self.request(obs), self.infer)

    def get_state(self) -> object:
        return self._queue.get_state()

    def set_state(self, state: object) -> None:
        self._queue.set_state(state)

    def close(self) -> None:
        self._queue.close()
        if self._ws is not None:
            self._ws.close()
            self._ws = None

    # --- the wire -------------------------------------------------------------------------------
    def request(self, obs: Observation) -> dict:
        """The observation map openpi's LIBERO example sends, under `self.keys`."""
        size, out = self.config.resize_size, {}
        for role, camera in (("image", self.config.camera), ("wrist_image", self.config.wrist_camera)):
            if role in self.keys:
                if camera not in obs.images:
                    raise ValueError(f"observation has no {camera!r} image (has {sorted(obs.images)})")
                out[self.keys[role]] = resize_with_pad(np.ascontiguousarray(obs.images[camera]), size, size)
        if "state" in self.keys:
            out[self.keys["state"]] = openpi_state(obs)
        if "prompt" in self.keys:
            out[self.keys["prompt"]] = str(obs.instruction)
        return out

    def infer(self, request: dict) -> np.ndarray:
        """Send one observation, return the answer's (H, 7) float64 chunk."""
        from websockets.exceptions import ConnectionClosed

        if self._ws is None:
            self._connect()
        try:
            self._ws.send(packb(request))
            answer = self._ws.recv(timeout=self.config.timeout_s)
        except TimeoutError:
            self._drop()  # a late answer would be read as the next one's
            raise self._error(f"no answer within timeout_s={self.config.timeout_s:g}") from None
        except ConnectionClosed as exc:
            self._drop()
            raise self._error(f"the connection closed: {_closed_reason(exc, self.config)}") from None
        if isinstance(answer, str):  # openpi's server sends the traceback, then closes (1011)
            self._drop()
            lines = [line for line in answer.strip().splitlines() if line.strip()]
            raise self._error(f"the server failed: {lines[-1].strip() if lines else '(empty traceback)'}")
        return self._chunk(answer)

    def _connect(self) -> None:
        from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
        from websockets.sync.client import connect

        cfg = self.config
        try:
            ws = connect(
                cfg.url,
                open_timeout=cfg.timeout_s,
                close_timeout=min(cfg.timeout_s, 5.0),
                compression=None,
                max_size=int(cfg.max_message_mb * 2**20),
            )
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:
            raise self._error(f"cannot connect ({type(exc).__name__}: {exc})") from None
        try:
            first = ws.recv(timeout=cfg.timeout_s)
            metadata = unpackb(first) if isinstance(first, bytes) else None
        except TimeoutError:
            ws.close()
            raise self._error(f"no metadata frame within timeout_s={cfg.timeout_s:g}") from None
        except ConnectionClosed as exc:
            raise self._error(f"closed before its metadata: {_closed_reason(exc, cfg)}") from None
        except (ValueError, msgpack.UnpackException) as exc:
            metadata, first = None, f"{type(exc).__name__}: {exc}"
        if not isinstance(metadata, dict):
            ws.close()
            raise self._error(f"the first frame is not a msgpack metadata map: {first!r:.120}")
        self._ws, self.server_metadata = ws, metadata

    def _chunk(self, frame: bytes) -> np.ndarray:
        try:
            answer = unpackb(frame)
        except (ValueError, TypeError, msgpack.UnpackException) as exc:
            raise self._error(f"the answer is not openpi msgpack ({type(exc).__name__}: {exc})") from None
        if not isinstance(answer, dict) or "actions" not in answer:
            what = sorted(map(str, answer)) if isinstance(answer, dict) else type(answer).__name__
            raise self._error(f"the answer must be a map with 'actions', got {what}")
        try:
            actions = np.asarray(answer["actions"], dtype=np.float64)
        except (TypeError, ValueError):
            raise self._error(f"'actions' is not numeric: {answer['actions']!r:.120}") from None
        if actions.ndim != 2 or actions.shape[0] < 1 or actions.shape[1] != ACTION_DIM:
            raise self._error(f"'actions' must have shape (H, {ACTION_DIM}), got {actions.shape}")
        if not np.all(np.isfinite(actions)):
            raise self._error("'actions' holds NaN or infinite values")
        timing = answer.get("server_timing")
        self.server_timing = timing if isinstance(timing, dict) else None
        return actions

    def _drop(self) -> None:
        if self._ws is not None:
            self._ws.close()
        self._ws = None

    def _error(self, message: str) -> RemotePolicyError:
        return OpenpiError(f"openpi server {self.config.url}: {message}")


class OpenpiError(RemotePolicyError):
    """The openpi server could not be reached, failed, or gave an unusable answer."""


def _closed_reason(exc, cfg: OpenpiPolicyConfig) -> str:
    frame = exc.rcvd or exc.sent
    code = getattr(frame, "code", None)
    if code == 1009:
        return (
            f"a message was larger than max_message_mb={cfg.max_message_mb:g} (raise it with --policy-args)"
        )
    return f"code {code}: {getattr(frame, 'reason', '') or type(exc).__name__}"


def build_openpi(action_spec: ActionSpec, env: str, kwargs: dict) -> OpenpiPolicy:
    """The registry's builder: `url=` plus any `OpenpiPolicyConfig` field (strings coerced)."""
    from sct_core.policies.factory import config_kwargs

    kw = config_kwargs("openpi", OpenpiPolicyConfig, kwargs, ("url",))
    return OpenpiPolicy(action_spec=action_spec, **kw)
