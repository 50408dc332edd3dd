"""Failure recovery (issue #11): every case reproduced on a real server, file or subprocess, and
checked for its message and for keeping what was already written.

- a slow or trickling policy server: one step's time is bounded (remote client deadlines);
- an evicted policy-server session: HTTP 409 with the reason, the episode ends as `error`;
- truncated, empty and random-bytes recordings: `replay --summary` / `--dry-run` say so in a line;
- a random-bytes or incomplete memory file: the message says what was found;
- the output-folder lock: a second holder is refused naming the pid, a dead holder's lock is taken;
- `calibrate --suites nosuch`, `--init-states 99`: one-line errors naming the valid range;
- `vla-sct app`: out-of-range task / initial state / window, unreadable or incompatible memory files
  (`--memory-reset`), a taken port, `--host 0.0.0.0`, a dead remote policy server.

The eval cases (errors on resume, set-up checks, signals, the lock on `--out`, out-of-range
actions) are in `test_recovery_eval.py`.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import json_numpy
import numpy as np
import pytest

from app.choice import app_memory_path
from app.main import AppConfig
from sct_core.config import SCTConfig, with_modules
from sct_core.controller import SCTController
from sct_core.envs.base import Observation
from sct_core.envs.tabletop import TabletopEnv
from sct_core.evaluation.lock import LOCK_NAME, FolderLockedError, OutputLock
from sct_core.features import features_for
from sct_core.memory import ExperienceMemory, MemoryFileError
from sct_core.policies.factory import make_policy
from sct_core.policies.remote import RemotePolicy, RemotePolicyError
from sct_core.policies.server import RunningServer, ServedStateful, build_app
from sct_core.recording import read_recording
from sct_core.runner import Episode

REPO = Path(__file__).parents[1]
VLA_SCT = Path(sys.executable).with_name("vla-sct")  # .venv/bin/vla-sct
ACTION = np.array([0.1, 0, 0, 0, 0, 0, 1.0])


def _obs() -> Observation:
    img = np.zeros((224, 224, 3), np.uint8)
    return Observation({"agentview": img}, np.zeros(3), np.array([1.0, 0, 0, 0]), 1.0, "lift", 0, 0.0, {})


# --- item 7: a step's time is bounded however slowly the server answers ------------------------
class SlowServer:
    """A raw HTTP server on 127.0.0.1 that answers every POST with a valid action after `delay`
    seconds, then sends the response one byte every `gap` seconds (headers included)."""

    def __init__(self, delay: float = 0.0, gap: float = 0.0):
        self.delay, self.gap, self.requests = delay, gap, 0
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self._listener.getsockname()[1]}"
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with conn:
            data = b""
            while b"\r\n\r\n" not in data:
                data += conn.recv(65536)
            head, body = data.split(b"\r\n\r\n", 1)
            length = next(
                int(line.split(b":")[1])
                for line in head.split(b"\r\n")
                if line.lower().startswith(b"content-length")
            )
            while len(body) < length:
                body += conn.recv(65536)
            self.requests += 1
            time.sleep(self.delay)
            answer = json_numpy.dumps(ACTION).encode()
            response = b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\n"
            response += b"content-length: %d\r\n\r\n%s" % (len(answer), answer)
            try:
                for i in range(len(response)):
                    conn.sendall(response[i : i + 1])
                    time.sleep(self.gap)
            except OSError:
                return  # the client gave up

    def close(self) -> None:
        self._listener.close()


def _act(remote: RemotePolicy):
    try:
        return remote.act(_obs())
    except RemotePolicyError as exc:
        return exc


@pytest.mark.timeout(60)
def test_trickling_server_times_out_within_the_attempt_limits():
    """~150 bytes at 0.05 s each is ~8 s: under httpx's per-read timeout it never timed out (each
    byte came within the timeout, so the answer arrived whole, late)."""
    server = SlowServer(gap=0.05)
    try:
        remote = RemotePolicy(server.url, timeout_s=0.5, retries=1, backoff_s=0.05, send_state=False)
        error = _act(remote)
        assert isinstance(error, RemotePolicyError), f"answered {error}"
        assert "failed 2 time(s)" in str(error) and "no answer within timeout_s=0.5" in str(error)
        assert server.requests == 2  # both attempts reached the server, and both were cut off
    finally:
        server.close()


@pytest.mark.timeout(60)
def test_answer_after_exactly_the_timeout_is_cut_off_by_the_step_deadline():
    server = SlowServer(delay=0.6)
    try:
        remote = RemotePolicy(
            server.url, timeout_s=0.6, retries=5, backoff_s=0.01, deadline_s=1.0, send_state=False
        )
        error = _act(remote)
        assert isinstance(error, RemotePolicyError), f"answered {error}"
        # the second attempt gets what is left of the step's second, not its own 0.6 s, and no
        # third attempt starts past the deadline although 5 retries were allowed
        assert "failed 2 time(s)" in str(error) and "no answer before deadline_s=1 (" in str(error)
        assert server.requests == 2
    finally:
        server.close()


@pytest.mark.timeout(60)
def test_slow_but_timely_answers_still_arrive():
    server = SlowServer(delay=0.2, gap=0.001)
    try:
        remote = RemotePolicy(server.url, timeout_s=3.0, retries=0, send_state=False, openvla_gripper=False)
        action = _act(remote)
        np.testing.assert_array_equal(action, ACTION)
        assert server.requests == 1  # the first attempt's answer, not a retry's
    finally:
        server.close()


# --- item 8: an evicted session answers 409, the episode ends as error with the reason -------------
def _episode(env, policy, seed: int) -> Episode:
    cfg = with_modules(SCTConfig(), "none")
    controller = SCTController(cfg, ExperienceMemory(), features_for(policy, cfg), env.action_spec)
    return Episode(env, policy, controller, 0, 0, seed=seed, protocol="first-success", max_steps=40)


@pytest.mark.timeout(120)
def test_evicted_session_ends_its_episode_as_error_with_the_reason(caplog):
    served = ServedStateful("scripted", lambda spec: make_policy("scripted", spec), max_sessions=1)
    server = RunningServer(build_app(served))
    env_a, env_b = (TabletopEnv("spatial", image_size=96, cameras=("agentview",)) for _ in range(2))
    try:
        a = _episode(env_a, make_policy("remote", env_a.action_spec, url=server.url), seed=1)
        b = _episode(env_b, make_policy("remote", env_b.action_spec, url=server.url), seed=2)
        assert a.start() is not None
        for _ in range(3):
            assert a.step() is not None
        assert b.start() is not None and b.step() is not None  # a second episode evicts the first
        with caplog.at_level(logging.WARNING, logger="sct_core.policies.server"):
            assert a.step() is None
        assert a.result.outcome == "error"
        assert (
            "HTTP 409" in a.result.error
            and "evicted" in a.result.error
            and "--max-sessions=1" in a.result.error
        )
        assert a.result.steps == 3 and len(a.records) == 3  # the steps it had are kept
        assert any("evicted session still in use" in r.getMessage() for r in caplog.records)
        assert b.step() is not None  # the newer episode goes on
    finally:
        env_a.close()
        env_b.close()
        server.stop()


# --- item 14: truncated, empty and random-bytes recordings -------------------------------------------
def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run(
        [str(VLA_SCT), *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO
    )


def _one_line_error(proc: subprocess.CompletedProcess, *fragments: str) -> None:
    assert proc.returncode != 0, proc.stdout
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    for fragment in fragments:
        assert fragment in proc.stderr, proc.stderr


@pytest.fixture(scope="module")
def inline_env():
    from test_recording import InlineEnv

    from sct_core.envs.rendering import close_renderer

    env = InlineEnv()
    yield env
    close_renderer(env.renderer)


@pytest.fixture(scope="module")
def episode_files(inline_env, tmp_path_factory):
    """A finished (compacted) 14-step recording, and the bytes of an open one (flushed each step)."""
    from test_recording import record_episode, simulate

    records = simulate(inline_env, 14)
    folder = tmp_path_factory.mktemp("rrd")
    finished = record_episode(inline_env, records, folder / "finished").path
    open_ = record_episode(inline_env, records, folder / "open", end=False, flush_every=1)
    open_bytes = open_.path.read_bytes()  # what a killed process leaves: no end marker
    open_.close()
    return finished, open_bytes


def test_replay_of_a_truncated_recording_says_where_it_ends(episode_files, tmp_path):
    finished, open_bytes = episode_files
    cut = tmp_path / "cut.rrd"
    data = finished.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.75)])
    summary = _cli("replay", str(cut), "--summary")
    assert summary.returncode == 0 and "Traceback" not in summary.stderr, summary.stderr
    assert re.search(r"truncated (after step \d+|before its first step)", summary.stdout), summary.stdout
    assert "outcome unknown" in summary.stdout and "self-stopped at step 14" not in summary.stdout
    dry = _cli("replay", str(cut), "--dry-run")
    assert dry.returncode == 1 and "truncated" in dry.stderr and dry.stdout.split()[-1] == str(cut)

    # a file cut while its episode was written keeps every whole step, and says which was last
    cut.write_bytes(open_bytes[: int(len(open_bytes) * 0.75)])
    rec = read_recording(cut)
    assert 0 < rec.num_steps < 14 and list(rec.steps) == list(range(rec.num_steps))
    summary = _cli("replay", str(cut), "--summary")
    # steps counted from 1 as the app counts: a file of steps 0..k (`StepRecord.step`) ends after step k+1
    assert f"truncated after step {rec.num_steps}, outcome unknown" in summary.stdout, summary.stdout
    assert f"logged        {rec.num_steps} steps" in summary.stdout

    # cut between two messages after its outcome record: the outcome is there, steps are missing
    boundaries, offset = [], 12
    while offset < len(data):
        offset += 16 + struct.unpack_from("<QQ", data, offset)[1]  # RRF2 framing: kind, length
        boundaries.append(offset)
    for end in reversed(boundaries[:-1]):
        cut.write_bytes(data[:end])
        rec = read_recording(cut)
        if rec.num_steps < 14 and rec.outcome is not None:
            break
    else:
        pytest.fail("no cut between messages keeps the outcome and loses steps")
    assert f"{rec.num_steps} of its 14 steps" in rec.truncation
    assert (
        "outcome record says failure self-stopped at step 14" in _cli("replay", str(cut), "--summary").stdout
    )

    # the whole file is complete
    dry = _cli("replay", str(finished), "--dry-run")
    assert dry.returncode == 0 and "complete, 14 steps, outcome failure" in dry.stderr, dry.stderr
    assert read_recording(finished).truncation is None


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "is empty (0 bytes)"),
        (bytes(range(256)) * 20, "is not an .rrd file"),
        (b"RRF2" + bytes(range(7, 256)) * 20, "holds no readable recording"),
    ],
    ids=["empty", "random", "rrd-header-then-garbage"],
)
@pytest.mark.parametrize("flag", ["--summary", "--dry-run"])
def test_replay_of_a_file_that_is_no_recording_is_one_line(tmp_path, content, message, flag):
    path = tmp_path / "bad.rrd"
    path.write_bytes(content)
    _one_line_error(_cli("replay", str(path), flag), "vla-sct replay:", str(path), message)
    assert path.read_bytes() == content  # checking never touches the file


# --- item 15: a memory file that cannot be read says what was found --------------------------------
def _memory_file(folder: Path) -> Path:
    mem = ExperienceMemory()
    rng = np.random.default_rng(0)
    mem.extend("spatial/0", rng.normal(size=(5, 8)), rng.normal(size=(5, 7)))
    mem.add_images("spatial/0", np.zeros((2, 16, 16, 3), np.uint8))
    return mem.save(folder / "memory.npz")


def _edited(path: Path, **changes) -> bytes:
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    for key, value in changes.items():
        arrays.pop(key) if value is None else arrays.__setitem__(key, value)
    edited = path.with_name("edited.npz")
    np.savez(edited, **arrays)
    return edited.read_bytes()


def test_unreadable_memory_files_say_what_was_found(tmp_path):
    good = _memory_file(tmp_path)
    data = good.read_bytes()
    npy = tmp_path / "x.npy"
    np.save(npy, np.zeros(3))
    cases = {
        "random bytes": (bytes(range(3, 256)) * 40, ["not a memory .npz", "starts with b'\\x03\\x04"]),
        "empty": (b"", ["empty file (0 bytes)"]),
        "one .npy array": (npy.read_bytes(), ["a single .npy array"]),
        "truncated zip": (data[: len(data) * 3 // 4], ["truncated or malformed"]),
        "missing key": (_edited(good, format_version=None), ["missing entry 'format_version'", "actions_0"]),
        "wrong version": (_edited(good, format_version=np.array(7)), ["format version 7", "expects 1"]),
        "shape mismatch": (
            _edited(good, actions_0=np.zeros((4, 7))),
            ["features_0 (5, 8) and actions_0 (4, 7)"],
        ),
    }
    for name, (content, fragments) in cases.items():
        path = tmp_path / f"{name}.npz"
        path.write_bytes(content)
        with pytest.raises(MemoryFileError) as err:
            ExperienceMemory.load(path)
        message = str(err.value)
        assert "pickled" not in message and "\n" not in message and str(path) in message, (name, message)
        for fragment in fragments:
            assert fragment in message, (name, message)
        assert path.read_bytes() == content  # a failed load never rewrites the file
    assert ExperienceMemory.load(good).num_steps("spatial/0") == 5


# --- item 5: one run per output folder ---------------------------------------------------------------
HOLDER = """
import sys
from sct_core.evaluation.lock import FolderLockedError, OutputLock
try:
    with OutputLock(sys.argv[1], command="eval"):
        print("locked", flush=True)
        sys.stdin.readline()  # hold the lock until told (or killed)
except FolderLockedError as exc:
    print(exc, file=sys.stderr)
    sys.exit(3)
"""


def _holder(folder: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(folder)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )


@pytest.mark.timeout(60)
def test_second_run_on_an_output_folder_is_refused_naming_the_holder(tmp_path):
    (tmp_path / "results.jsonl").write_text('{"episode": 1}\n')
    child = _holder(tmp_path)
    try:
        assert child.stdout.readline().strip() == "locked"
        with pytest.raises(FolderLockedError, match=f"in use by another run: pid {child.pid} \\(eval") as err:
            OutputLock(tmp_path).acquire()
        assert err.value.pid == child.pid
        child.communicate("\n", timeout=30)  # the holder finishes: its lock goes with it
        assert child.returncode == 0 and not (tmp_path / LOCK_NAME).exists()
        with OutputLock(tmp_path, command="eval") as lock:
            second = _holder(tmp_path)  # now this process holds it and a second process is refused
            _, err_text = second.communicate(timeout=30)
            assert second.returncode == 3 and f"pid {os.getpid()}" in err_text and lock.held
        assert not (tmp_path / LOCK_NAME).exists()
    finally:
        if child.poll() is None:
            child.kill()
    assert (tmp_path / "results.jsonl").read_text() == '{"episode": 1}\n'  # nothing else touched


@pytest.mark.timeout(60)
def test_a_dead_holders_lock_is_taken_over(tmp_path):
    child = _holder(tmp_path)
    assert child.stdout.readline().strip() == "locked"
    child.kill()  # kill -9: no chance to release
    child.wait(timeout=30)
    stale = json.loads((tmp_path / LOCK_NAME).read_text())
    assert stale["pid"] == child.pid
    with OutputLock(tmp_path) as lock:
        mine = json.loads(lock.path.read_text())
        assert mine["pid"] == os.getpid() and mine["token"] != stale["token"]
    assert not lock.path.exists()


def test_a_live_pid_that_is_not_the_holder_does_not_keep_the_lock(tmp_path):
    """A lock naming a live pid with another start time (the pid was reused) is stale."""
    path = tmp_path / LOCK_NAME
    path.write_text(
        json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "start": "1", "token": "t"})
    )
    with OutputLock(tmp_path):
        assert json.loads(path.read_text())["token"] != "t"
    path.write_text(json.dumps({"pid": os.getpid(), "host": "elsewhere", "token": "t"}))
    with pytest.raises(FolderLockedError, match=f"on host elsewhere .*delete {path}"):
        OutputLock(tmp_path).acquire()
    path.write_text("garbage")
    with pytest.raises(FolderLockedError, match="unreadable; delete it if no run is writing there"):
        OutputLock(tmp_path).acquire()
    assert path.read_text() == "garbage"  # a lock it cannot judge is left alone


# --- item 10 (calibrate): out-of-range choices are one line naming the valid range -------------------
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--suites", "nosuch"], "--suites: unknown suite 'nosuch'; choose from spatial, object, goal, long"),
        (["--suites", "spatial", "nosuch"], "unknown suite 'nosuch'"),
        (
            ["--init-states", "99"],
            "--first-state + --init-states must be at most 50 (initial states per task), got 0 + 99",
        ),
        (["--suites", "long", "--tasks-per-suite", "7"], "--tasks-per-suite must be in 1..6"),
    ],
)
def test_calibrate_rejects_out_of_range_choices_in_one_line(args, message):
    _one_line_error(_cli("calibrate", *args, timeout=60), "vla-sct calibrate: ", message)


# --- items 9-13: `vla-sct app` start-up: one line before the page starts, never a lost file ---------
def _app(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(VLA_SCT), "app", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **(env or {})},
        cwd=REPO,
    )


def _default_sigint() -> None:
    # A test run started in the background (nohup, `cmd &` without job control) ignores SIGINT,
    # and a child inherits that: Python then installs no KeyboardInterrupt handler, so Ctrl+C
    # would never reach the app. Give the child the default, as an interactive shell would.
    signal.signal(signal.SIGINT, signal.default_int_handler)


class RunningApp:
    """`vla-sct app` in a subprocess, up once it prints its URL; stopped with Ctrl+C (SIGINT)."""

    def __init__(self, *args: str, env: dict | None = None):
        self.proc = subprocess.Popen(
            [str(VLA_SCT), "app", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **(env or {})},
            cwd=REPO,
            preexec_fn=_default_sigint,
        )
        self.url = None
        try:
            for line in self.proc.stdout:
                if "vla-sct app: open " in line:
                    self.url = line.split("open ", 1)[1].split()[0]
                    break
        finally:
            if self.url is None:
                self.proc.kill()
        assert self.url, self.proc.communicate()[1]

    def stop(self) -> tuple[str, str]:
        self.proc.send_signal(signal.SIGINT)
        try:  # a loaded 2-core machine has taken over a minute to close the page and its env
            out, err = self.proc.communicate(timeout=240)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        return out, err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--init-state", "50"],
            "--init-state must be in 0..49 (the initial states of task spatial/0), got 50",
        ),
        (
            ["--init-state", "-1"],
            "--init-state must be in 0..49 (the initial states of task spatial/0), got -1",
        ),
        (["--task", "99"], "--task must be in 0..7 (the tasks of suite spatial), got 99"),
        (["--suite", "long", "--task", "6"], "--task must be in 0..5 (the tasks of suite long), got 6"),
        (
            ["--sct.window", "221"],
            "--sct.window 221 is longer than the step limit of task spatial/0, 220 steps",
        ),
        (["--max-steps", "30", "--sct.window", "31"], "step limit of task spatial/0, 30 steps (--max-steps)"),
    ],
)
@pytest.mark.timeout(120)
def test_app_rejects_out_of_range_choices_before_the_page_starts(args, message):
    _one_line_error(_app(*args, "--port", "0"), "vla-sct app: ", message)


@pytest.mark.timeout(300)
def test_app_with_an_unreadable_memory_file_stops_and_keeps_it(tmp_path, monkeypatch):
    bad = tmp_path / "memory.npz"
    bad.write_bytes(b"hello, not a zip")
    proc = _app("--memory", str(bad), "--port", "0")
    _one_line_error(proc, f"vla-sct app: {bad}: not a memory .npz", "pass --memory-reset to start empty")
    assert bad.read_bytes() == b"hello, not a zip"

    cache = tmp_path / "cache"  # the default file of the suite and policy, in the cache folder
    with monkeypatch.context() as m:
        m.setenv("XDG_CACHE_HOME", str(cache))
        default = app_memory_path(AppConfig().run, "spatial")
    assert default.parent == cache / "vla-sct" and default.name.startswith(
        "memory-embedded-spatial-scripted-"
    )
    default.parent.mkdir(parents=True)
    default.write_bytes(b"")
    proc = _app("--port", "0", env={"XDG_CACHE_HOME": str(cache)})
    _one_line_error(proc, f"{default}: empty file (0 bytes)")
    assert default.exists() and default.read_bytes() == b""

    # an incompatible one (features of size 8; the run's are 16x16 grayscale = 256)
    mem = ExperienceMemory()
    mem.extend("spatial/0", np.ones((5, 8)), np.zeros((5, 7)))
    other = mem.save(tmp_path / "other.npz")
    before = other.read_bytes()
    proc = _app("--memory", str(other), "--port", "0", "--warmup-episodes", "0", timeout=180)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert f"vla-sct app: {other}: task 'spatial/0' holds features of shape (5, 8)" in proc.stderr
    assert "have size 256" in proc.stderr and other.read_bytes() == before

    # --memory-reset: starts empty, the old file moved aside unchanged
    app = RunningApp("--memory", str(bad), "--memory-reset", "--port", "0", "--warmup-episodes", "0")
    _, err = app.stop()
    aside = [p for p in tmp_path.glob("memory.npz.reset-*")]
    assert len(aside) == 1 and aside[0].read_bytes() == b"hello, not a zip" and not bad.exists()
    assert f"--memory-reset: moved {bad} to {aside[0]}; starting with an empty memory" in err


@pytest.mark.timeout(300)
def test_app_on_a_taken_port_fails_and_port_0_picks_a_free_one():
    taken = socket.create_server(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        proc = _app("--port", str(port))
        _one_line_error(proc, f"vla-sct app: port {port} is in use", "--port 0 for any free one")
        app = RunningApp("--port", "0", "--warmup-episodes", "0", "--host", "0.0.0.0")
        _, err = app.stop()
    finally:
        taken.close()
    assert not app.url.endswith(f":{port}")
    assert "warning: binding 0.0.0.0: anyone on your network can drive this app" in err
    assert "Traceback" not in err


@pytest.mark.timeout(300)
def test_app_with_a_dead_policy_server_says_so_on_the_page_and_in_the_console():
    from app.main import AppConfig, check_start, serve, started
    from sct_core.stack import PolicySpec, RunSpec

    dead = "http://127.0.0.1:9"
    app = RunningApp("--policy", "remote", "--url", dead, "--port", "0")
    _, err = app.stop()
    lines = [line for line in err.splitlines() if "no policy server answers" in line]
    assert len(lines) == 1 and lines[0].startswith("vla-sct app: warning: no policy server")
    assert "Traceback" not in err

    run = RunSpec(policy=PolicySpec(name="remote", url=dead), image_size=64, record="none", warmup_episodes=4)
    cfg = AppConfig(run=run, port=0)
    reason = check_start(cfg, "vla-sct app")
    assert reason.startswith(f"no policy server answers at {dead}")
    with serve(cfg) as (session, _):
        assert started(cfg, session, reason, "vla-sct app")
        assert session.view.page.outcome.content == f"**error:** {reason}"
        assert session.memory.tasks() == []  # no warm-up against a dead server


def test_a_lock_leaves_no_folder_it_made_when_nothing_was_written_and_keeps_one_that_was(tmp_path):
    out = tmp_path / "new" / "run"
    with OutputLock(out):
        assert (out / LOCK_NAME).exists()
    assert not (tmp_path / "new").exists()  # both folders it made are gone again
    with OutputLock(out):
        (out / "episodes.jsonl").write_text("{}\n")
    assert (out / "episodes.jsonl").read_text() == "{}\n" and not (out / LOCK_NAME).exists()
    empty = tmp_path / "existing"
    empty.mkdir()
    with OutputLock(empty):
        pass
    assert empty.is_dir()  # a folder that was there before stays, empty or not
