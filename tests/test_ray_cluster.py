"""`vla-sct eval --backend ray --ray-address` on a real Ray cluster of two nodes on this host (two
`ray start`, each with its own raylet, temp dir and ports): an eval runs across both, one node is
killed while it runs an episode, and the run still ends with every episode once, with the outcome
a local run of the same command gives. An address where no cluster answers is one line, before
the first episode."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from sct_core.evaluation.commands import eval_main
from sct_core.evaluation.results import ResultsStore

pytestmark = pytest.mark.timeout(300)  # a cap for a loaded host, not a speed target

RAY = str(Path(sys.executable).with_name("ray"))
# Two tasks x 4 states, one round of 8, no warm-up: 8 episodes of at most 80 steps (about 1 s
# each), some successes and some failures, so that a changed outcome would show.
ARGS = [
    "--suite", "spatial", "--tasks", "0", "1", "--episodes-per-task", "4", "--warmup-episodes", "0",
    "--round-size", "8", "--max-steps", "80", "--image-size", "32", "--record", "none", "--modules", "none",
]  # fmt: skip
VOLATILE = ("wall_time_s",)
# The head notices a lost node after 2 missed health checks of 0.5 s (Ray's default: 5 of 3 s).
HEAD_ENV = {"RAY_health_check_period_ms": "500", "RAY_health_check_failure_threshold": "2"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes() -> dict[int, tuple[int, int]]:
    """pid -> (parent pid, process group) of every live process (fields 4 and 5 of /proc/PID/stat)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if fields[0] != "Z":
            out[int(entry.name)] = (int(fields[1]), int(fields[2]))
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


class Node:
    """One `ray start --block` in a session of its own: what it starts (GCS, raylet, agents and
    the raylet's workers) stays in its process group, so killing the group loses exactly this
    node, as a host that dies would, and cleaning up touches nothing else on the machine."""

    def __init__(self, name: str, root: Path, args: list[str], env: dict[str, str]) -> None:
        self.log = root / f"{name}.log"
        temp = root / name  # its own session, sockets and logs
        cmd = [RAY, "start", "--block", "--node-ip-address=127.0.0.1", "--num-cpus=1", f"--temp-dir={temp}"]
        # workers on ports the OS picks, like Ray's own multi-node tests on one host (cluster_utils)
        cmd += ["--min-worker-port=0", "--max-worker-port=0", "--object-store-memory=100000000"]
        cmd += [f"--dashboard-agent-listen-port={_free_port()}", "--include-log-monitor=false"]
        cmd += ["--disable-usage-stats", *args]
        with open(self.log, "wb") as log:
            self.proc = subprocess.Popen(
                cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )

    def wait_started(self, timeout: float = 60) -> None:
        deadline = time.time() + timeout
        while "Ray runtime started" not in self.log.read_text(errors="replace"):
            assert self.proc.poll() is None, f"ray start exited: {self.log.read_text()[-2000:]}"
            assert time.time() < deadline, f"ray start did not start: {self.log.read_text()[-2000:]}"
            time.sleep(0.2)

    def pids(self) -> set[int]:
        """Its process group, and their children: the raylet puts each worker in a group of its own."""
        procs = _processes()
        mine = {pid for pid, (_, group) in procs.items() if group == self.proc.pid}
        while more := {pid for pid, (parent, _) in procs.items() if parent in mine} - mine:
            mine |= more
        return mine

    def running_episode(self) -> bool:
        """A worker of this node is inside an episode (Ray names it after the task it runs)."""
        return any(_cmdline(pid).startswith("ray::_ray_job") for pid in self.pids())

    def kill(self) -> None:
        """SIGKILL to all of it at once, no shutdown: as when its host is lost."""
        pids = self.pids()  # first: once the raylet is dead, its workers are no longer its children
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.proc.wait(timeout=30)


def _episodes(out: Path) -> list[dict]:
    return [{k: v for k, v in e.items() if k not in VOLATILE} for e in ResultsStore(out).read_episodes()]


@pytest.fixture
def cluster():
    """A head and a second node, both on 127.0.0.1 with 1 CPU each; stopped however the test ends."""
    root = Path(tempfile.mkdtemp(prefix="vsct-ray-", dir="/tmp"))  # Ray's socket paths: < 108 bytes
    env = {**os.environ, "MUJOCO_GL": "egl", "RAY_USAGE_STATS_ENABLED": "0"}
    port = _free_port()
    nodes = []
    try:
        nodes.append(
            Node("head", root, ["--head", f"--port={port}", "--include-dashboard=false"], {**env, **HEAD_ENV})
        )
        nodes[0].wait_started()
        nodes.append(Node("worker", root, [f"--address=127.0.0.1:{port}"], env))
        nodes[1].wait_started()
        yield f"127.0.0.1:{port}", nodes[1]
    finally:
        for node in reversed(nodes):
            node.kill()
        shutil.rmtree(root, ignore_errors=True)


def _saved(out: Path) -> int:
    path = out / "episodes.jsonl"
    return path.read_text().count("\n") if path.exists() else 0


def _trace_rows(out: Path) -> Counter:
    """Rows per episode in the run's merged traces (one per control step)."""
    return Counter(pq.read_table(out / "traces.parquet", columns=["episode_id"]).column(0).to_pylist())


@pytest.mark.slow
def test_eval_survives_a_lost_node_with_every_episode_once(cluster, tmp_path):
    address, worker = cluster
    # --out relative to the driver's folder, which is not the folder the nodes were started in
    cmd = [sys.executable, "-m", "sct_core.cli", "eval", *ARGS, "--backend", "ray", "--ray-address", address]
    env = {**os.environ, "MUJOCO_GL": "egl", "RAY_USAGE_STATS_ENABLED": "0"}
    out, log = tmp_path / "cluster", tmp_path / "driver.log"
    with open(log, "wb") as f:
        driver = subprocess.Popen([*cmd, "--out", "cluster"], cwd=tmp_path, env=env, stdout=f, stderr=f)
    try:
        killed, deadline = False, time.time() + 180
        while driver.poll() is None and time.time() < deadline and not killed:
            if _saved(out) >= 1 and worker.running_episode():
                worker.kill()  # the second node, in the middle of one of its episodes
                killed = True
            time.sleep(0.05)
        assert killed, f"no episode of the second node to interrupt: {log.read_text()[-2000:]}"
        driver.wait(timeout=max(1.0, deadline - time.time()))
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    assert driver.returncode == 0, log.read_text()[-3000:]
    local = tmp_path / "local"
    assert eval_main([*ARGS, "--out", str(local)]) == 0  # the same command, in one process

    got, want = _episodes(out), _episodes(local)
    assert len(want) == 8 and {e["outcome"] for e in want} == {"success", "failure"}
    ids = [e["episode_id"] for e in got]
    assert len(ids) == len(set(ids)) == 8  # the lost node's episode ran again, once, elsewhere
    assert sorted(got, key=lambda e: e["episode_id"]) == sorted(want, key=lambda e: e["episode_id"])
    assert _trace_rows(out) == _trace_rows(local)  # written in the driver's folder, each once


def test_unreachable_cluster_is_one_line_before_the_first_episode(tmp_path, capsys):
    out = tmp_path / "o"
    address = f"127.0.0.1:{_free_port()}"  # nothing listens there
    assert eval_main([*ARGS, "--backend", "ray", "--ray-address", address, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"vla-sct eval: --ray-address {address}: no Ray cluster answers there")
    assert ResultsStore(out).read_episodes() == []
    assert not out.exists() or not any(out.iterdir()), sorted(
        p.name for p in out.iterdir()
    )  # nothing written


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--ray-address", "127.0.0.1:6379"], "--ray-address needs --backend ray"),
        (["--backend", "ray", "--ray-address", "head-node"], "--ray-address must be HOST:PORT"),
    ],
)
def test_bad_ray_address_flags_are_one_line(tmp_path, capsys, flags, message):
    assert eval_main([*ARGS, *flags, "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith(f"vla-sct eval: {message}")
