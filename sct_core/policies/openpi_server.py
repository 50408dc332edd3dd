"""`vla-sct serve-policy --protocol openpi`: serve one of our policies over openpi's websocket protocol.

The protocol of openpi's `src/openpi/serving/websocket_policy_server.py` (see `openpi`): one
persistent websocket per client (a thread each, so many clients at once); on connect our metadata
(a msgpack map), then for each binary frame (an observation map: `observation/image`,
`observation/wrist_image`, `observation/state`, `prompt`) one map with `actions` (H, 7) in LIBERO's
convention (gripper -1 open, +1 close) and `server_timing`. A request that cannot be answered gets a
text frame with the traceback, then the connection closes with 1011, as openpi's server does (our
server keeps serving the others). `GET /healthz` answers OK.

The observation is turned back into our `Observation` (images as sent, eef quaternion from the
axis-angle, gripper opening from the finger joints) and given to the model's own path
(`observation_inputs` + `predict_chunk`): what it would do in-process. Served: policies that act from
images + state (`tinyvla`, `openvla`), one model shared by all connections behind a lock. `scripted`
is refused: it reads privileged simulator state (object poses) that openpi's observation does not
carry; serve it over `--protocol openvla`, whose vla-sct extension sends that state.
"""

from __future__ import annotations

import http
import logging
import threading
import time
import traceback

import numpy as np

from sct_core.envs.base import Observation
from sct_core.errors import VlaSctError
from sct_core.policies.libero_state import observation_from_state
from sct_core.policies.openpi import DEFAULT_KEYS, packb, unpackb
from sct_core.policies.openvla_conventions import check_image, gripper_to_env

log = logging.getLogger(__name__)


def observation_from_openpi(request, camera: str = "agentview", wrist_camera: str = "wrist") -> Observation:
    """Our `Observation` of an openpi LIBERO observation map; ValueError naming a bad field."""
    if not isinstance(request, dict):
        raise ValueError(f"the request must be a msgpack map, got {type(request).__name__}")
    missing = [
        k for k in (DEFAULT_KEYS["image"], DEFAULT_KEYS["state"], DEFAULT_KEYS["prompt"]) if k not in request
    ]
    if missing:
        raise ValueError(
            f"the request lacks {', '.join(missing)} (has {', '.join(sorted(map(str, request)))})"
        )
    images = {camera: check_image(request[DEFAULT_KEYS["image"]], DEFAULT_KEYS["image"])}
    if DEFAULT_KEYS["wrist_image"] in request:
        images[wrist_camera] = check_image(request[DEFAULT_KEYS["wrist_image"]], DEFAULT_KEYS["wrist_image"])
    try:
        return observation_from_state(images, request[DEFAULT_KEYS["state"]], request[DEFAULT_KEYS["prompt"]])
    except ValueError as exc:
        raise ValueError(f"{DEFAULT_KEYS['state']} / {DEFAULT_KEYS['prompt']}: {exc}") from None


class ServedChunks:
    """A model policy (`OpenVLAPolicy`: tinyvla, openvla) answering with its action chunk: openpi
    requests here, OFT's `/act` in `oft_server`. The answer is the part of the predicted chunk the
    checkpoint itself executes open-loop (its `num_open_loop_steps`: 4 of the tiny VLA's 8, all 8
    of an OFT LIBERO checkpoint's), so a client that runs the whole answer (OFT's eval, remote-oft
    by default) acts as the local policy does."""

    def __init__(self, policy):
        self.policy, self.name = policy, policy.name
        self._lock = threading.Lock()  # one model for every connection

    def metadata(self) -> dict:
        return {
            "server": "vla-sct",
            "policy": self.name,
            "action_convention": "libero (gripper -1 open, +1 close)",
        }

    def raw_chunk(self, obs: Observation) -> np.ndarray:
        """(K, 7) in OpenVLA's raw convention (gripper 0 close, 1 open), as the model predicts it,
        K its open-loop steps."""
        with self._lock:
            image, wrist, proprio = self.policy.observation_inputs(obs)
            chunk = self.policy.predict_chunk(image, obs.instruction, None, wrist, proprio)
        return chunk[: max(1, int(getattr(self.policy, "open_loop_steps", len(chunk))))]

    def answer(self, request) -> dict:
        cfg = self.policy.config
        raw = self.raw_chunk(observation_from_openpi(request, cfg.camera, cfg.wrist_camera))
        return {"actions": np.stack([gripper_to_env(a) for a in raw]).astype(np.float32)}


class ChunkServeError(VlaSctError, ValueError):
    """This policy cannot be served over a protocol without privileged state (openpi, OFT)."""


def build_served_chunks(cfg) -> ServedChunks:
    """The model policy `cfg.policy` served over `cfg.protocol` (openpi or oft); the scripted one
    is refused, naming the protocol that carries its state."""
    from sct_core.policies.factory import make_policy

    spec = cfg.policy
    if spec.entry.serves != "model":
        raise ChunkServeError(
            f"serve-policy --protocol {cfg.protocol} serves policies that act from images + state "
            f"(tinyvla, openvla); --policy {spec.name} reads privileged simulator state that "
            f"{cfg.protocol}'s observation does not carry: serve it with --protocol openvla"
        )
    return ServedChunks(make_policy(spec.name, None, **spec.kwargs(cfg.suite)))


def _health(connection, request):
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


def handler(served: ServedChunks):
    """The per-connection loop of openpi's `WebsocketPolicyServer._handler`, on a thread."""
    from websockets.exceptions import ConnectionClosed
    from websockets.frames import CloseCode

    def handle(ws) -> None:
        ws.send(packb(served.metadata()))
        prev_total = None
        while True:
            try:
                start = time.monotonic()
                request = unpackb(ws.recv())
                infer = time.monotonic()
                answer = served.answer(request)
                answer["server_timing"] = {"infer_ms": (time.monotonic() - infer) * 1000}
                if prev_total is not None:
                    answer["server_timing"]["prev_total_ms"] = prev_total * 1000
                ws.send(packb(answer))
                prev_total = time.monotonic() - start
            except ConnectionClosed:
                return
            except Exception:  # noqa: BLE001 - openpi's answer to any failure: traceback, then 1011
                log.exception("policy %s failed on a request from %s", served.name, ws.remote_address)
                try:
                    ws.send(traceback.format_exc())
                    ws.close(
                        CloseCode.INTERNAL_ERROR,
                        "Internal server error. Traceback included in previous frame.",
                    )
                except ConnectionClosed:
                    pass
                return

    return handle


def start_server(served: ServedChunks, host: str = "127.0.0.1", port: int = 0, max_message_mb: float = 8.0):
    """A websockets sync server (not yet serving: call `serve_forever()`, `shutdown()` to stop);
    its port is `server.socket.getsockname()[1]`."""
    from websockets.sync.server import serve

    return serve(
        handler(served),
        host,
        port,
        compression=None,
        max_size=int(max_message_mb * 2**20),
        process_request=_health,
    )


def main_openpi(cfg) -> int:
    """`serve-policy --protocol openpi` (called by `server.main` with its `ServeConfig`)."""
    served = build_served_chunks(cfg)
    with start_server(served, cfg.host, cfg.port, cfg.max_body_mb) as server:
        port = server.socket.getsockname()[1]
        print(f"serving policy {served.name!r} over openpi's protocol on ws://{cfg.host}:{port}", flush=True)
        server.serve_forever()
    return 0
