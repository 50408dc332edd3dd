"""OpenVLA-OFT's `POST /act` on loopback: our client (`--policy remote-oft`) against a server written
here from OFT's spec alone (a tiny http.server), and our server (`serve-policy --protocol oft`)
against a client written here the same way. The spec (moojink/openvla-oft, vla-scripts/deploy.py,
experiments/robot/openvla_utils.py get_vla_action, experiments/robot/libero/run_libero_eval.py
prepare_observation / process_action): the body is json_numpy JSON of {"full_image", "wrist_image",
"state" (8: eef pos, axis-angle, gripper qpos), "instruction"}; the answer is a JSON list of
json_numpy 7-vectors (OpenVLA's gripper: 1 open, 0 close), or "error"."""

from __future__ import annotations

import json
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import httpx
import json_numpy
import numpy as np
import pytest
from chunk_forks import check_forks_use_the_snapshot_queue, marked_chunk

from sct_core.envs.base import Observation
from sct_core.evaluation.commands import eval_main
from sct_core.policies.oft import OftError, OftPolicy
from sct_core.policies.server import RunningServer, ServeConfig, main
from sct_core.policies.spec import PolicySpec

K = 8  # OFT's LIBERO NUM_ACTIONS_CHUNK
OPEN = 1.0  # OpenVLA's raw gripper "open"


class FakeOft:
    """An OFT-protocol server: records (client port, decoded body) per request and answers
    `answer(body, n)` (n: the request's index): a Python object sent as json_numpy JSON, bytes as
    they are, or None to close the connection without an answer."""

    def __init__(self, answer=None):
        self.requests: list[dict] = []
        self.ports: list[int] = []
        self.answer = answer or (lambda body, n: [a for a in marked_chunk(n, K, OPEN)])
        fake = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"  # keep-alive, as uvicorn

            def do_POST(self):  # noqa: N802 - http.server's name
                body = json_numpy.loads(self.rfile.read(int(self.headers["Content-Length"])))
                n = len(fake.requests)
                fake.requests.append(body)
                fake.ports.append(self.client_address[1])
                out = fake.answer(body, n)
                if out is None:
                    self.close_connection = True
                    return
                data = out if isinstance(out, bytes) else json_numpy.dumps(out).encode()
                self.send_response(200)
                self.send_header("content-type", "application/json")
                self.send_header("content-length", str(len(data)))
                self.end_headers()
                try:
                    self.wfile.write(data)
                except BrokenPipeError:  # the client gave up waiting (the timeout test)
                    pass

            def do_GET(self):  # noqa: N802 - deploy.py has no GET route: 404, as FastAPI's
                self.send_error(404)

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def stop(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def fake():
    server = FakeOft()
    yield server
    server.stop()


def _eval(url: str, out, *extra: str, steps: int = 30, tasks: tuple[str, ...] = ("0",)) -> int:
    flags = {
        "--policy": "remote-oft", "--url": url, "--suite": "spatial", "--episodes-per-task": "1",
        "--warmup-episodes": "0", "--max-steps": str(steps), "--image-size": "64",
        "--record": "none", "--modules": "none", "--out": str(out),
    }  # fmt: skip
    return eval_main([*(x for kv in flags.items() for x in kv), "--tasks", *tasks, *extra])


def _obs() -> Observation:
    image = np.zeros((224, 224, 3), np.uint8)
    return Observation({"agentview": image, "wrist": image}, np.zeros(3), np.eye(4)[0], 1.0, "go", 0, 0.0)


def _episodes(out) -> list[dict]:
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]


# --- our client: OFT's observation, chunks executed whole, one connection --------------------------
def test_eval_sends_oft_observations_and_executes_whole_chunks(fake, tmp_path):
    assert _eval(fake.url, tmp_path / "out") == 0
    (episode,) = _episodes(tmp_path / "out")
    assert episode["outcome"] != "error", episode
    assert len(fake.requests) == math.ceil(episode["steps"] / K) >= 2
    for body in fake.requests:
        assert set(body) == {"full_image", "wrist_image", "state", "instruction"}
        for key in ("full_image", "wrist_image"):  # 64 px renders, resized to OFT's 224 here
            assert body[key].dtype == np.uint8 and body[key].shape == (224, 224, 3)
        assert body["state"].dtype == np.float64 and body["state"].shape == (8,)
        assert np.all(np.isfinite(body["state"]))
        assert isinstance(body["instruction"], str) and body["instruction"].strip()
    state = fake.requests[0]["state"]
    assert state[6] == pytest.approx(-state[7]) and 0 <= state[6] <= 0.04 + 1e-9  # finger joints
    assert np.linalg.norm(state[3:6]) <= 2 * np.pi  # an axis-angle, not a quaternion's parts
    assert len(set(fake.ports)) == 1  # one keep-alive connection for the whole episode


def test_replan_steps_executes_the_first_actions_of_each_chunk(fake, tmp_path):
    assert _eval(fake.url, tmp_path / "out", "--replan-steps", "3") == 0
    (episode,) = _episodes(tmp_path / "out")
    assert len(fake.requests) == math.ceil(episode["steps"] / 3)


def test_prefetch_steps_asks_ahead_on_the_same_connection(fake, tmp_path):
    """--prefetch-steps 2 (test_prefetch.py has the rule): a request goes out when 2 actions are
    left, from step 5 on every K - 3 steps (its chunk's first 3 actions were run from the old one),
    the last one possibly answered after the episode's end."""
    assert _eval(fake.url, tmp_path / "out", "--prefetch-steps", "2") == 0
    (episode,) = _episodes(tmp_path / "out")
    assert episode["outcome"] != "error", episode
    # the set-up check's one request (the chunk's length, to check the prefetch against), then the episode's
    assert len(fake.requests) == 1 + 1 + (episode["steps"] - 1) // (K - 3)
    assert len(set(fake.ports)) == 1  # the background request reuses the keep-alive connection


def test_a_prefetch_the_served_chunk_cannot_hold_is_refused_before_any_episode(fake, tmp_path, capsys):
    assert _eval(fake.url, tmp_path / "out", "--prefetch-steps", str(K - 1)) == 2
    assert f"--prefetch-steps <= {K - 2}" in capsys.readouterr().err
    assert not (tmp_path / "out" / "episodes.jsonl").exists() or not _episodes(tmp_path / "out")


def test_chunk_actions_are_executed_in_order_with_the_gripper_mapped():
    server = FakeOft(lambda body, n: [a for a in marked_chunk(n, 3, 0.0 if n else OPEN)])
    policy = OftPolicy(server.url, wrist_camera="", send_state=False, timeout_s=5)
    obs = _obs()
    try:
        actions = [policy.act(obs) for _ in range(4)]
    finally:
        policy.close()
        server.stop()
    np.testing.assert_allclose([a[0] for a in actions], [0.0, 0.01, 0.02, 0.1])
    assert [a[-1] for a in actions] == [-1.0, -1.0, -1.0, 1.0]  # raw 1 (open) -> -1, raw 0 -> +1
    assert set(server.requests[0]) == {"full_image", "instruction"}


# --- misbehaving servers: one line naming the server and the cause --------------------------------
@pytest.mark.parametrize(
    "answer, message",
    [
        (lambda b, n: [np.zeros(6)] * K, r"shape \(K, 7\), got \(8, 6\)"),
        (lambda b, n: [np.full(7, np.nan)] * K, "NaN"),
        (lambda b, n: "error", "answered 'error'"),
        (lambda b, n: "hello", "not json_numpy JSON"),
        (lambda b, n: b"<html>oops</html>", "not json_numpy JSON"),
        (lambda b, n: np.zeros(7), r"shape \(K, 7\), got \(7,\)"),
        (lambda b, n: [["a"] * 7], "not a numeric action chunk"),
        (lambda b, n: None, "RemoteProtocolError"),  # closed without an answer
    ],
)
def test_malformed_answers_and_closed_connections_are_clear_errors(answer, message):
    server = FakeOft(answer)
    policy = OftPolicy(server.url, timeout_s=5, retries=0)
    obs = _obs()
    try:
        with pytest.raises(OftError, match=message) as info:
            policy.act(obs)
        assert server.url in str(info.value) and "\n" not in str(info.value)
    finally:
        policy.close()
        server.stop()


def test_replan_steps_is_for_chunked_server_policies():
    spec = PolicySpec(name="remote-oft", url="http://h:1", replan_steps=2)
    assert spec.kwargs("spatial")["replan_steps"] == 2
    with pytest.raises(ValueError, match="--replan-steps is for --policy openpi or remote-oft, not remote"):
        PolicySpec(name="remote", url="http://h:1", replan_steps=2)
    with pytest.raises(ValueError, match="--replan-steps must be >= 1"):
        PolicySpec(name="openpi", url="ws://h:1", replan_steps=0)


def test_refused_and_silent_servers_name_the_server_and_cause(tmp_path):
    obs = _obs()
    with pytest.raises(OftError, match=r"http://127.0.0.1:1/act failed 1 time.*ConnectError"):
        OftPolicy("http://127.0.0.1:1", retries=0, timeout_s=2).act(obs)
    server = FakeOft(lambda b, n: time.sleep(3) or [np.zeros(7)])
    try:
        with pytest.raises(OftError, match="no answer within timeout_s=0.5"):
            OftPolicy(server.url, timeout_s=0.5, retries=0).act(obs)
    finally:
        server.stop()
    with pytest.raises(ValueError, match="url must look like http://"):
        OftPolicy("ws://127.0.0.1:8777")


def test_a_failing_server_ends_its_episode_and_the_run_goes_on(tmp_path):
    server = FakeOft(lambda b, n: "error" if n == 0 else [a for a in marked_chunk(n, K, OPEN)])
    try:
        assert _eval(server.url, tmp_path / "out", tasks=("0", "1")) == 3
    finally:
        server.stop()
    first, second = _episodes(tmp_path / "out")
    assert (
        first["outcome"] == "error" and "answered 'error'" in first["error"] and server.url in first["error"]
    )
    assert second["outcome"] != "error"


# --- forks: the queue is in the snapshot, the server is asked again -------------------------------
def test_forks_execute_the_snapshot_queue_then_ask_the_server_again(fake):
    check_forks_use_the_snapshot_queue(
        PolicySpec(name="remote-oft", url=fake.url, policy_args=("replan_steps=4",)), fake.requests, 4
    )


# --- our server: a client written from the spec gets (K, 7) chunks ---------------------------------
@pytest.fixture(scope="module")
def oft_server():
    from sct_core.policies.oft_server import build_oft_app

    _, app = build_oft_app(
        ServeConfig(policy=PolicySpec(name="tinyvla", device="cpu"), port=0, protocol="oft")
    )
    server = RunningServer(app)
    yield server
    server.stop()


def _body(**changes) -> dict:
    rng = np.random.default_rng(0)
    body = {
        "full_image": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "wrist_image": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "state": np.array([0.1, 0.0, 0.3, 3.1, 0.0, 0.0, 0.04, -0.04]),
        "instruction": "pick up the black bowl and place it on the plate",
    }
    body.update(changes)
    return {k: v for k, v in body.items() if v is not None}


def test_serve_policy_oft_answers_chunks_to_a_client_written_from_the_spec(oft_server):
    url = oft_server.url + "/act"
    with httpx.Client(timeout=60) as client:
        answers = []
        for _ in range(2):
            response = client.post(url, content=json_numpy.dumps(_body()))
            assert response.status_code == 200
            answers.append(json_numpy.loads(response.text))
        double = client.post(url, content=json_numpy.dumps({"encoded": json_numpy.dumps(_body())}))
        bad = client.post(url, content=json_numpy.dumps(_body(state=np.zeros(3))))
        no_image = client.post(url, content=json_numpy.dumps(_body(full_image=None)))
        after = client.post(url, content=json_numpy.dumps(_body()))
    for answer in answers:
        assert isinstance(answer, list) and len(answer) >= 1
        chunk = np.stack(answer)
        assert chunk.shape[1] == 7 and np.all(np.isfinite(chunk))
    np.testing.assert_array_equal(np.stack(answers[0]), np.stack(answers[1]))
    np.testing.assert_array_equal(np.stack(json_numpy.loads(json.loads(double.text))), np.stack(answers[0]))
    assert bad.status_code == 422 and "'body.state' must be 8" in bad.json()["detail"]
    assert no_image.status_code == 422 and "'full_image'" in no_image.json()["detail"]
    assert after.status_code == 200  # the server kept serving
    health = httpx.get(oft_server.url + "/health", timeout=10).json()
    assert health["protocol"] == "oft" and health["action_convention"].startswith("openvla")


def test_remote_oft_against_serve_policy_oft_runs_an_episode(oft_server, tmp_path):
    assert _eval(oft_server.url, tmp_path / "out", steps=24) == 0
    (episode,) = _episodes(tmp_path / "out")
    assert episode["outcome"] != "error" and episode["steps"] == 24


def test_serve_policy_oft_refuses_the_scripted_policy(capsys):
    assert (
        main(["--policy", "scripted", "--protocol", "oft", "--port", "0"], prog="vla-sct serve-policy") == 2
    )
    assert "privileged simulator state" in capsys.readouterr().err
