"""`vla-sct app`: the interactive debugger page at http://127.0.0.1:8080 (embedded benchmark,
scripted stand-in policy, all SCT modules on by default)."""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import tyro
import viser

from app.choice import EpisodeChoice, SessionOptions
from app.from_eval import check_first, check_folder, eval_settings
from app.layout import build_page
from app.session import Session
from app.tune_rows import choose_row
from app.view import SCENE_HZ, AppView
from sct_core.envs.factory import suites_for
from sct_core.errors import VlaSctError, command
from sct_core.evaluation.evaluated_episodes import find_episode
from sct_core.exposure import exposure_warning
from sct_core.memory import ExperienceMemory, MemoryFileError
from sct_core.preflight import (
    SetupError,
    check_cameras,
    check_choice,
    check_memory,
    check_policy_server,
    check_port_free,
    check_window,
)
from sct_core.stack import RunSpec, suite_tasks

APP_WARMUP_EPISODES = 4
DEFAULT_RECORD_DIR = next(f for f in dataclasses.fields(RunSpec) if f.name == "record_dir").default


def _app_run() -> RunSpec:
    return RunSpec(warmup_episodes=APP_WARMUP_EPISODES)


@dataclass(frozen=True)
class AppConfig:
    """Open the VLA-SCT debugger in the browser. `--memory` defaults to
    ~/.cache/vla-sct/memory-<env>-<suite>-<policy>-<key>.npz (one per policy and settings);
    `--warmup-episodes` fill an empty memory. Two evaluated episodes side by side:
    `--compare RUN_A [RUN_B] [--episodes ID_A ID_B]`; the episodes a row flipped against the
    baseline: `--flips DIR [--row ROW]` (docs/app-compare.md)."""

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
    warmup_at_start: bool | None = None
    """Warm an empty memory up at the start, in a process beside the page (usable meanwhile; the
    memory is swapped in between two steps when ready, the log says from which step). None: yes on
    the embedded env; no on LIBERO, where the episodes take minutes on a 2-core host: the Memory
    tab's Warm up fills the memory on demand, saved for every later start."""
    learn_online: bool = False
    """Add each successful episode to the memory (off: re-runs see the same memory)."""
    scene_hz: float = SCENE_HZ
    """3-D view redraws per second while playing (1 keeps software WebGL responsive; GPU browsers: 10)."""
    memory_reset: bool = False
    """Start with an empty memory: the memory file is renamed aside (to FILE.reset-<time>), never
    overwritten. Without it, an unreadable or incompatible memory file stops the app."""
    from_dir: Annotated[Path | None, tyro.conf.arg(name="from")] = None
    """A `vla-sct eval` output folder: list its episodes and open any of them as recorded (its
    states replayed, exact on any machine) or re-simulated live (the folder's env, policy, image
    size and step cap replace those flags)."""
    episode: str | None = None
    """With --from: the episode id to open first (default: the folder's first evaluated episode)."""
    resimulate: bool = False
    """With --from: re-simulate the first episode instead of replaying its recorded states."""
    out: Path | None = None
    """Folder for everything the app writes: its recordings (OUT/recordings, unless --record-dir
    names another) and the warmed-up memory file (unless --memory names one). Default: recordings
    in ./recordings, the memory in ~/.cache/vla-sct."""
    tune_from: Path | None = None
    """Traces of a `vla-sct eval` run (its folder or a .parquet file): a Tune tab shows `vla-sct
    tune`'s stop curves with the tau slider's value marked. An ablation folder's rows are
    read one at a time (a Row selector)."""
    tune_row: str | None = None
    """With --tune-from: the row to open (default: the row with all SCT modules)."""

    def __post_init__(self) -> None:
        self.run.single("the app")
        if not self.scene_hz > 0:
            raise ValueError(f"scene_hz must be > 0, got {self.scene_hz}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")
        if self.out is not None and self.run.record_dir == DEFAULT_RECORD_DIR:
            object.__setattr__(self, "run", self.run.replace(record_dir=Path(self.out) / "recordings"))

    def options(self) -> SessionOptions:
        return SessionOptions(self.run, self.learn_online, self.out)

    def replace(self, **changes) -> AppConfig:
        """A copy with app fields and/or run fields (`suite=...`, `policy=...`) changed."""
        run_fields = {f.name for f in dataclasses.fields(RunSpec)}
        run = {k: changes.pop(k) for k in list(changes) if k in run_fields}
        return dataclasses.replace(self, run=self.run.replace(**run), **changes)


def create_app(server: viser.ViserServer, cfg: AppConfig) -> Session:
    """Build page, view and session on `server` and open the first episode (paused); with
    `--from`, the folder's first evaluated episode (or `--episode`), as recorded."""
    if cfg.from_dir is not None:
        check_folder(cfg.from_dir)
        check_first(cfg.from_dir, cfg.episode, cfg.resimulate)
        cfg = cfg.replace(**eval_settings(cfg.from_dir, cfg.run.policy.trust_remote_code))
    run = cfg.run
    choice = EpisodeChoice(run.suite, cfg.task, cfg.init_state, cfg.seed, run.protocol)
    sct = run.controller_config()
    session = Session(cfg.options(), choice, sct)
    tune_row = choose_row(cfg.tune_from, cfg.tune_row) if cfg.tune_from is not None else None
    page = build_page(
        server, session.requests, sct, suites_for(run.env), run.suite, cfg.from_dir, cfg.tune_from, tune_row
    )
    session.attach(AppView(server, page, cfg.scene_hz))
    session.open()
    if cfg.from_dir is not None:
        first = page.evaluated.episodes[0] if cfg.episode is None else find_episode(cfg.from_dir, cfg.episode)
        session.open_evaluated(cfg.from_dir, first["episode_id"], first["row"], cfg.resimulate)
    return session


@contextlib.contextmanager
def serve(cfg: AppConfig) -> Iterator[tuple[Session, str]]:
    """Start the page on `cfg.host:cfg.port` (port 0: a free one); yield the session and the URL;
    close both on exit. Used by `main`, the tests and the benchmark."""
    check_port_free(cfg.host, cfg.port)
    server = viser.ViserServer(host=cfg.host, port=cfg.port, label="vla-sct", verbose=False)
    try:
        if cfg.port and server.get_port() != cfg.port:  # taken since the check: viser moved on
            check_port_free(cfg.host, cfg.port)
        try:
            session = create_app(server, cfg)
        except SetupError:
            raise
        except Exception as exc:  # noqa: BLE001 - a policy or env that cannot be built: one line
            raise SetupError(f"cannot set up the app: {type(exc).__name__}: {exc}") from None
        try:
            yield session, f"http://{cfg.host}:{server.get_port()}"
        finally:
            session.close()
            if session.view.page.evaluated is not None:  # --from: its compare page, if opened
                session.view.page.evaluated.close()
    finally:
        server.stop()


def check_start(cfg: AppConfig, prog: str) -> str | None:
    """Before the server starts (`SetupError`, one line): task and initial state, window, cameras,
    the memory file (`--memory-reset` moves it aside), the port. Returns why the remote policy
    server cannot be reached (the app still starts and shows it), else None."""
    run = cfg.run
    task = check_choice(suite_tasks(run.env, run.suite), cfg.task, cfg.init_state)
    check_window(run.sct, [task], run.max_steps)
    check_cameras(run.env_cameras(), run.sct)
    check_port_free(cfg.host, cfg.port)  # before --memory-reset moves anything
    path = cfg.options().memory_path(run.suite)
    if cfg.memory_reset and path.exists():
        aside = path.with_name(f"{path.name}.reset-{time.strftime('%Y%m%d-%H%M%S')}")
        path.rename(aside)
        print(
            f"{prog}: --memory-reset: moved {path} to {aside}; starting with an empty memory", file=sys.stderr
        )
    elif path.exists():
        try:
            ExperienceMemory.load(path)
        except MemoryFileError as exc:
            raise SetupError(f"{exc}; move it away, or pass --memory-reset to start empty") from None
    if run.policy.entry.needs_url:
        try:
            check_policy_server(run.policy.url)
        except SetupError as exc:
            return str(exc)
    return None


def started(cfg: AppConfig, session: Session, unreachable: str | None, prog: str) -> bool:
    """Once the stack is built: False (and one line) if the memory does not fit its features or
    images; else show an unreachable policy server on the page, or start the warm-up."""
    image = (cfg.run.image_size, cfg.run.image_size, 3)
    try:
        check_memory(session.memory, session.memory_path, session.stack.features.dim, image)
    except SetupError as exc:
        print(f"{prog}: {exc}; pass --memory-reset to start empty", file=sys.stderr)
        return False
    if unreachable:
        session.view.show_error(unreachable)
    elif cfg.run.warmup_episodes > 0 and session.needs_warm_up():
        at_start = cfg.warmup_at_start if cfg.warmup_at_start is not None else cfg.run.env != "libero"
        if at_start:  # beside the page, which is usable meanwhile (`app.warmup_background`)
            session.warm_up_beside = True
            session.warm_up_in_background()
        else:
            session.view.show_note(LAZY_MEMORY_NOTE)
    return True


LAZY_MEMORY_NOTE = (
    "The memory for this task is empty, so SCT's gate (A) and stop check (C) have nothing to "
    "compare with yet: press Warm up on the Memory tab to fill it (bare episodes; minutes on LIBERO), "
    "saved for every later start (or start with --warmup-at-start)."
)


@command
def main(argv: list[str], prog: str) -> int:
    if "--compare" in argv or "--flips" in argv:  # the compare and flip views: app/compare_main.py
        from app.compare_main import compare_main

        return compare_main(argv, prog)
    try:
        cfg = tyro.cli(AppConfig, args=argv, prog=prog)
        if cfg.from_dir is not None:  # checked here, not in AppConfig: tyro would box the message
            check_folder(cfg.from_dir)
            check_first(cfg.from_dir, cfg.episode, cfg.resimulate)
            cfg = cfg.replace(**eval_settings(cfg.from_dir, cfg.run.policy.trust_remote_code))
        if cfg.tune_from is not None:
            choose_row(cfg.tune_from, cfg.tune_row)  # no traces, no such row, a row of mixed runs: one line
        unreachable = check_start(cfg, prog)
    except VlaSctError:
        raise  # one line and its class's exit code (`command`)
    except ValueError as exc:  # a plain ValueError (a bad flag value): one line, before the server starts
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. --from a folder without run.json
        print(f"{prog}: cannot read {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    warning = exposure_warning(cfg.host, "this app (and the policy it runs)")
    if warning:
        print(f"{prog}: warning: {warning}", file=sys.stderr)
    if unreachable:
        print(f"{prog}: warning: {unreachable}", file=sys.stderr)
    try:
        with serve(cfg) as (session, url):
            if not started(cfg, session, unreachable, prog):
                return 2
            with contextlib.suppress(KeyboardInterrupt):  # Ctrl+C as soon as the URL shows
                print(f"vla-sct app: open {url}  (Ctrl+C to quit)", flush=True)
                while True:
                    time.sleep(1.0)
    except KeyboardInterrupt:  # Ctrl+C while the page starts or closes: quit without a traceback
        return 130
    return 0
