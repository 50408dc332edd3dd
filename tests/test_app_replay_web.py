"""`vla-sct replay FILE --web` ends the Rerun web viewer it started when it is stopped (issue 26
defect 9): the real command in a subprocess, the real viewer (the `rerun` script and the binary it
starts), stopped with SIGINT (Ctrl+C) or SIGTERM; afterwards none of the processes it started is
left. And `vla-sct app --out DIR` writes its recordings and its memory file under DIR."""

from __future__ import annotations

import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.choice import SessionOptions, app_memory_path
from app.main import AppConfig, serve
from sct_core.stack import RunSpec, build_stack


def free_port_pair() -> int:
    for _ in range(50):
        with socket.socket() as a, socket.socket() as b:
            a.bind(("127.0.0.1", 0))
            port = a.getsockname()[1]
            try:
                b.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
        return port
    raise RuntimeError("no two free consecutive ports")


def descendants(pid: int) -> set[int]:
    """Every living process below `pid` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    spec = RunSpec(image_size=64, record_dir=out, max_steps=5)
    with build_stack(spec) as stack:
        episode = stack.episode(0, 0, seed=0, observers=[stack.recorder])
        episode.run()
        stack.recorder.close()
    (path,) = out.glob("*.rrd")
    return path


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_replay_web_leaves_no_viewer_running_when_stopped(recording, sig):
    port = free_port_pair()
    cmd = [sys.executable, "-m", "sct_core.cli", "replay", str(recording), "--web", "--web-port", str(port)]
    # a run started in the background by a non-interactive shell inherits SIGINT ignored (so
    # would the command): give the child the default Ctrl+C a terminal user's command has
    restore = lambda: signal.signal(signal.SIGINT, signal.default_int_handler)  # noqa: E731
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=restore
    )
    try:
        with selectors.DefaultSelector() as ready:  # never block the test on a silent command
            ready.register(proc.stdout, selectors.EVENT_READ)
            assert ready.select(timeout=120), "replay printed nothing in 120 s"
        line = proc.stdout.readline()
        assert "Rerun web viewer: open http://127.0.0.1:" in line, line + proc.stderr.read()
        end = time.monotonic() + 120
        started: set[int] = set()
        while time.monotonic() < end:  # the script and the viewer binary it starts
            started = descendants(proc.pid)
            names = {Path(f"/proc/{p}/exe").resolve().name for p in started if alive(p)}
            if "rerun" in names and len(started) >= 2:
                break
            time.sleep(0.2)
        assert len(started) >= 2, f"the viewer did not start: {started}"
        os.kill(proc.pid, sig)  # to the command only, as a supervisor or `kill` does
        assert proc.wait(timeout=60) == 130
        end = time.monotonic() + 15
        while time.monotonic() < end and any(alive(p) for p in started):
            time.sleep(0.1)
        assert not [p for p in started if alive(p)], "processes the replay started outlived it"
    finally:
        for p in descendants(proc.pid) | {proc.pid}:
            if alive(p):
                os.kill(p, signal.SIGKILL)


def test_the_app_writes_its_recordings_and_memory_under_out(tmp_path):
    out = tmp_path / "out"
    cfg = AppConfig(run=RunSpec(image_size=64, max_steps=5), port=0, out=out)
    assert cfg.run.record_dir == out / "recordings"
    options = SessionOptions(cfg.run, out=cfg.out)
    assert options.memory_path("spatial") == out / app_memory_path(cfg.run, "spatial").name
    with serve(cfg) as (session, _url):
        session.run_to_end()
        session.warm_up(1)
        written = [session.stack.recorder.path, session.memory_path]
    for path in written:
        assert Path(path).is_relative_to(out), path
    assert list((out / "recordings").glob("*.rrd"))
    # an explicit --record-dir or --memory still wins
    mine = AppConfig(run=RunSpec(record_dir=tmp_path / "mine"), port=0, out=out)
    assert mine.run.record_dir == tmp_path / "mine"
