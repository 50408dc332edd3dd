"""`vla-sct app`: the interactive debugger page at http://127.0.0.1:8080 (embedded benchmark,
scripted stand-in policy, all SCT modules on by default)."""

from __future__ import annotations

import os

# The app is a web server, usually without a display: render offscreen through EGL unless the
# user chose a backend. This must run before mujoco is first imported (by the imports below).
os.environ.setdefault("MUJOCO_GL", "egl")

import contextlib  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Literal  # noqa: E402

import tyro  # noqa: E402
import viser  # noqa: E402

from app.layout import build_page  # noqa: E402
from app.session import EpisodeChoice, Session, SessionOptions  # noqa: E402
from app.view import SCENE_HZ, AppView  # noqa: E402
from app.wiring import build_recorder, suites_for  # noqa: E402
from sct_core.config import SCTConfig, with_modules  # noqa: E402


@dataclass(frozen=True)
class AppConfig:
    """Open the VLA-SCT debugger in the browser."""

    env: Literal["embedded", "libero"] = "embedded"
    """Benchmark: the embedded MuJoCo tabletop or real LIBERO (needs the [libero] extra)."""
    suite: str = "spatial"
    """Suite to open (embedded: spatial, object, goal, long; libero: libero_spatial, ...)."""
    task: int = 0
    """Task id within the suite."""
    init_state: int = 0
    """Stored initial state of the task."""
    seed: int = 0
    """Episode seed (policy noise and perturbation sampling)."""
    protocol: Literal["first-success", "self-stop"] = "first-success"
    """first-success ends at the first step where the goal holds; self-stop only on a stop or the limit."""
    policy: Literal["scripted", "openvla", "remote"] = "scripted"
    """Policy: the scripted stand-in, a local OpenVLA checkpoint, or a remote OpenVLA-protocol server."""
    url: str | None = None
    """Server URL for --policy remote (e.g. http://gpu-box:8000)."""
    checkpoint: Path | None = None
    """Local OpenVLA checkpoint folder for --policy openvla."""
    unnorm_key: str | None = None
    """OpenVLA action un-normalisation key (e.g. libero_spatial) for openvla / remote."""
    center_crop: bool = False
    """OpenVLA's 0.9-area centre crop (LIBERO fine-tunes were trained with crop augmentation)."""
    host: str = "127.0.0.1"
    """Interface to serve the page on (127.0.0.1: this machine only)."""
    port: int = 8080
    """Port of the page (0: any free port)."""
    memory: Path | None = None
    """Experience memory file (default ~/.cache/vla-sct/memory-<env>-<suite>.npz)."""
    warmup_episodes: int = 4
    """Bare-policy episodes run to fill an empty memory for the chosen task (0: none)."""
    learn_online: bool = False
    """Add each successful episode to the memory (off: re-runs see the same memory)."""
    modules: Literal["none", "ab", "c", "all"] = "all"
    """SCT modules at start: none, ab (evaluation + perturbation), c (termination), all."""
    scene_hz: float = SCENE_HZ
    """3-D view redraws per second while playing (1 keeps software WebGL responsive; GPU browsers: 10)."""
    record: Literal["all", "failures", "none"] = "all"
    """Record episodes to Rerun .rrd files: all, only failures, or none."""
    record_dir: Path = Path("recordings")
    """Folder the .rrd files go to."""
    record_codec: Literal["av1", "h264", "jpeg"] = "av1"
    """How recorded camera frames are stored (av1: smallest, decoded by the Rerun viewer itself;
    h264: a native viewer needs ffmpeg; jpeg: an image per step)."""
    sct: SCTConfig = field(default_factory=SCTConfig)
    """Initial SCT settings (the sliders start here)."""

    def __post_init__(self) -> None:
        if self.env == "libero":
            from sct_core.envs.libero_tasks import SUITE_ALIASES

            # Accept the short names (spatial, object, goal, long) for LIBERO too.
            object.__setattr__(self, "suite", SUITE_ALIASES.get(self.suite, self.suite))
        suites = suites_for(self.env)
        if self.suite not in suites:
            raise ValueError(
                f"suite must be one of {', '.join(suites)} for --env {self.env}; got {self.suite!r}"
            )
        if not self.scene_hz > 0:
            raise ValueError(f"scene_hz must be > 0, got {self.scene_hz}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")
        if self.policy == "remote" and not self.url:
            raise ValueError("--policy remote needs --url (the OpenVLA-protocol server)")
        if self.policy == "openvla" and self.checkpoint is None:
            raise ValueError("--policy openvla needs --checkpoint (a local OpenVLA checkpoint folder)")


def create_app(server: viser.ViserServer, cfg: AppConfig) -> Session:
    """Build page, view and session on `server` and open the first episode (paused)."""
    sct = with_modules(cfg.sct, cfg.modules)
    policy_kwargs = {"url": cfg.url, "checkpoint_dir": cfg.checkpoint, "unnorm_key": cfg.unnorm_key}
    if cfg.policy != "scripted":
        policy_kwargs["center_crop"] = cfg.center_crop
    options = SessionOptions(
        cfg.env, cfg.policy, policy_kwargs, cfg.memory, cfg.warmup_episodes, cfg.learn_online
    )
    choice = EpisodeChoice(cfg.suite, cfg.task, cfg.init_state, cfg.seed, cfg.protocol)
    session = Session(
        options, choice, sct, build_recorder(cfg.record, cfg.record_dir, cfg.record_codec), cfg.record
    )
    page = build_page(server, session, sct, suites_for(cfg.env), cfg.suite)
    session.attach(page, AppView(server, page, cfg.scene_hz))
    session.open()
    return session


@contextlib.contextmanager
def serve(cfg: AppConfig) -> Iterator[tuple[Session, str]]:
    """Start the page on `cfg.host:cfg.port` (port 0: a free one); yield the session and the URL;
    close both on exit. Used by `main`, the tests and the benchmark."""
    server = viser.ViserServer(host=cfg.host, port=cfg.port, label="vla-sct", verbose=False)
    try:
        session = create_app(server, cfg)
        try:
            yield session, f"http://{cfg.host}:{server.get_port()}"
        finally:
            session.close()
    finally:
        server.stop()


def main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(AppConfig, args=argv, prog=prog)
    with serve(cfg) as (session, url):
        if cfg.warmup_episodes > 0 and session.needs_warm_up():
            session.request_warm_up()
        print(f"vla-sct app: open {url}  (Ctrl+C to quit)", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(1.0)
    return 0
