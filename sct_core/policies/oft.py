"""A `Policy` that asks a server speaking OpenVLA-OFT's `POST /act` (`--policy remote-oft --url ...`).

Works with OFT's own `vla-scripts/deploy.py` (default port 8777) and with `vla-sct serve-policy
--protocol oft`; the wire format is in `oft_protocol`. What is sent, as OFT's LIBERO eval
(`experiments/robot/libero/run_libero_eval.py`, `prepare_observation`): `full_image` and
`wrist_image` rotated 180° and resized to 224 with OpenVLA's JPEG round trip + lanczos (our LIBERO
env renders that orientation and does that resize itself; any other size is resized here, see
`preprocess_image`), `state` (`libero_state`: eef position, axis-angle, the two finger joints) and
`instruction`. No centre crop here: deploy.py crops itself when started with `--center_crop True`.

The answer is an action chunk (K, 7) in OpenVLA's gripper convention, mapped to LIBERO's as the
eval's `process_action` does (`gripper_to_env`), and executed open-loop: its first `replan_steps`
actions (default: all of it, as the eval's `num_open_loop_steps` = `NUM_ACTIONS_CHUNK`), then the
server is asked again. Calls are bounded as `remote`'s (`http_transport`: deadlines, retries, capped
answers, one keep-alive connection); a refused, closed or silent server and a malformed answer
raise `OftError` naming the server and the cause, which ends the episode as "error".

Forks: the queued actions are part of the snapshot (`action_queue`); a restored or forked episode
asks the server again from its own observation once they run out. `prefetch_steps` (off by
default) overlaps the next request with the physics of a chunk's last actions (`action_queue`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sct_core.envs.base import ActionSpec, Observation, TaskSpec, validate_action
from sct_core.policies.action_queue import ActionQueue, check_prefetch
from sct_core.policies.http_transport import HttpLimits, JsonHttpClient, RemotePolicyError
from sct_core.policies.libero_state import libero_state
from sct_core.policies.oft_protocol import decode_chunk, encode_request
from sct_core.policies.openvla_conventions import RESIZE_MODES, gripper_to_env, preprocess_image
from sct_core.policies.remote import act_url


class OftError(RemotePolicyError):
    """The OFT server could not be reached, failed, or gave an unusable answer."""


@dataclass(frozen=True)
class OftPolicyConfig(HttpLimits):
    url: str  # OFT server base URL or its /act endpoint, e.g. http://127.0.0.1:8777
    replan_steps: int | None = None  # actions of each chunk executed before asking again; None: all
    camera: str = "agentview"
    wrist_camera: str = "wrist"  # "" sends no wrist image (checkpoints with num_images_in_input=1)
    send_state: bool = True  # the 8-number proprio state (read by use_proprio checkpoints)
    resize: str = "auto"  # OpenVLA's JPEG + lanczos step: auto (if not 224 yet) | always | never
    openvla_gripper: bool = True  # the answer uses OpenVLA's gripper convention (OFT's LIBERO does)
    requery_on_restore: bool = False  # a restored episode drops its queued actions: asks at once
    prefetch_steps: int = 0  # ask this many steps before a chunk ends (`action_queue`); 0: wait

    def __post_init__(self):
        act_url(self.url)
        super().__post_init__()
        if self.replan_steps is not None and not (
            isinstance(self.replan_steps, int)
            and not isinstance(self.replan_steps, bool)
            and self.replan_steps >= 1
        ):
            raise ValueError(f"replan_steps must be an integer >= 1 or None, got {self.replan_steps!r}")
        if self.resize not in RESIZE_MODES:
            raise ValueError(f"resize must be one of {', '.join(RESIZE_MODES)}, got {self.resize!r}")
        check_prefetch(self.prefetch_steps, self.replan_steps)

    @property
    def act_url(self) -> str:
        return act_url(self.url)


class OftPolicy:
    name = "remote-oft"

    def __init__(self, url: str, action_spec: ActionSpec | None = None, **kwargs):
        self.config = OftPolicyConfig(url=url, **kwargs)
        self.action_spec = action_spec
        self._http = JsonHttpClient(self.config)
        cfg = self.config
        self._queue = ActionQueue(cfg.requery_on_restore, cfg.replan_steps, cfg.prefetch_steps)

    # --- Policy ---------------------------------------------------------------------------------
    def reset(self, task: TaskSpec, seed: int) -> None:
        self._queue.clear()  # deploy.py keeps nothing between requests: nothing to tell it

    def act(self, obs: Observation) -> np.ndarray:
        return self._queue.next(lambda: self.request(obs), self.answer)

    def get_state(self) -> object:
        return self._queue.get_state()

    def set_state(self, state: object) -> None:
        self._queue.set_state(state)

    def close(self) -> None:
        self._queue.close()
        self._http.close()

    def check_prefetch_with(self, obs: Observation) -> None:
        """With --prefetch-steps the chunk must be longer than the steps it is asked ahead, and its
        length only the server knows: ask it once for `obs` (a run's set-up check, before the
        first episode) and check the prefetch against it."""
        if self.config.prefetch_steps:
            check_prefetch(self.config.prefetch_steps, None, len(self.chunk(obs)))

    # --- the wire -------------------------------------------------------------------------------
    def request(self, obs: Observation) -> bytes:
        """The body OFT's LIBERO eval posts for `obs`."""
        cfg = self.config
        images = []
        for camera in (cfg.camera, cfg.wrist_camera):
            if not camera:
                images.append(None)
                continue
            if camera not in obs.images:
                raise ValueError(f"observation has no {camera!r} image (has {sorted(obs.images)})")
            images.append(preprocess_image(obs.images[camera], crop=False, resize=cfg.resize))
        state = libero_state(obs) if cfg.send_state else None
        return encode_request(images[0], obs.instruction, images[1], state)

    def chunk(self, obs: Observation) -> np.ndarray:
        """Ask the server; its chunk (K, 7) in our convention (gripper -1 open, +1 close)."""
        return self.answer(self.request(obs))

    def answer(self, body: bytes) -> np.ndarray:
        """Post `body` (`request`'s); the server's chunk (K, 7) in our convention."""
        url = self.config.act_url
        try:
            raw = decode_chunk(self._http.post(url, body).text)
        except RemotePolicyError as exc:  # names the URL and the transport's cause
            raise OftError(f"OFT server: {exc}") from None
        except ValueError as exc:
            raise OftError(f"OFT server {url}: {exc}") from None
        convert = gripper_to_env if self.config.openvla_gripper else validate_action
        try:
            return np.stack([convert(a) for a in raw])
        except ValueError as exc:
            raise OftError(f"OFT server {url}: {exc}") from None


def build_oft(action_spec: ActionSpec, env: str, kwargs: dict) -> OftPolicy:
    """The registry's builder: `url=` plus any `OftPolicyConfig` field (strings coerced)."""
    from sct_core.policies.factory import config_kwargs

    kw = config_kwargs("remote-oft", OftPolicyConfig, kwargs, ("url",))
    return OftPolicy(action_spec=action_spec, **kw)
