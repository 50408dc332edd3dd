"""`vla-sct app`: the interactive debugger page at http://127.0.0.1:8080 (embedded benchmark,
scripted stand-in policy, all SCT modules on by default)."""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Annotated

import tyro
import viser

from app.layout import build_page
from app.session import EpisodeChoice, Session, SessionOptions
from app.view import SCENE_HZ, AppView
from sct_core.envs.factory import suites_for
from sct_core.stack import RunSpec

APP_WARMUP_EPISODES = 4


def _app_run() -> RunSpec:
    return RunSpec(warmup_episodes=APP_WARMUP_EPISODES)


@dataclass(frozen=True)
class AppConfig:
    """Open the VLA-SCT debugger in the browser. `--memory` defaults to
    ~/.cache/vla-sct/memory-<env>-<suite>.npz; `--warmup-episodes` fill an empty memory."""

    run: Annotated[RunSpec, tyro.conf.arg(name="")] = field(default_factory=_app_run)
    task: int = 0
    """Task id within the suite."""
    init_state: int = 0
    """Stored initial state of the task."""
    seed: int = 0
    """Episode seed (policy noise and perturbation sampling)."""
    host: str = "127.0.0.1"
    """Interface to serve the page on (127.0.0.1: this machine only)."""
    port: int = 8080
    """Port of the page (0: any free port)."""
    learn_online: bool = False
    """Add each successful episode to the memory (off: re-runs see the same memory)."""
    scene_hz: float = SCENE_HZ
    """3-D view redraws per second while playing (1 keeps software WebGL responsive; GPU browsers: 10)."""

    def __post_init__(self) -> None:
        self.run.single("the app")
        if not self.scene_hz > 0:
            raise ValueError(f"scene_hz must be > 0, got {self.scene_hz}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")

    def replace(self, **changes) -> AppConfig:
        """A copy with app fields and/or run fields (`suite=...`, `policy=...`) changed."""
        run_fields = {f.name for f in dataclasses.fields(RunSpec)}
        run = {k: changes.pop(k) for k in list(changes) if k in run_fields}
        return dataclasses.replace(self, run=self.run.replace(**run), **changes)


def create_app(server: viser.ViserServer, cfg: AppConfig) -> Session:
    """Build page, view and session on `server` and open the first episode (paused)."""
    run = cfg.run
    choice = EpisodeChoice(run.suite, cfg.task, cfg.init_state, cfg.seed, run.protocol)
    sct = run.controller_config()
    session = Session(SessionOptions(run, cfg.learn_online), choice, sct)
    page = build_page(server, session, sct, suites_for(run.env), run.suite)
    session.attach(AppView(server, page, cfg.scene_hz))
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
        if cfg.run.warmup_episodes > 0 and session.needs_warm_up():
            session.request_warm_up()
        print(f"vla-sct app: open {url}  (Ctrl+C to quit)", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(1.0)
    return 0
