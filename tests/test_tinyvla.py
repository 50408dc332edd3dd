"""The tiny VLA end to end on data the tests make themselves: collect, train, save, reload, act.

A few expert demos are collected at a small render size, a smoke model is trained for one epoch,
and the checkpoint folder is loaded three ways that must agree exactly: `AutoModel` with
`trust_remote_code=True` in a clean interpreter, `OpenVLAPolicy` (the path a real OpenVLA
checkpoint takes) and `make_policy("tinyvla")`. Bad datasets must fail with one clear line.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import httpx
import numpy as np
import pytest

from sct_core.data.collect import CollectArgs, collect
from sct_core.data.dataset import load_demos, read_failures
from sct_core.data.lerobot_v3 import read_committed
from sct_core.data.schema import DatasetError
from sct_core.policies.factory import make_policy, tinyvla_checkpoint
from sct_core.policies.openvla import OpenVLAPolicy
from sct_core.policies.openvla_protocol import decode_answer, encode_request
from sct_core.policies.server import RunningServer, ServedOpenVLA, build_app
from sct_core.training.tensors import BINS, action_token_index, chunk_indices, norm_stats
from sct_core.training.train import TrainArgs, train

SIZE = 32  # model input side of the smoke model


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demos") / "spatial"
    collect(
        CollectArgs(
            out=out, suite="spatial", init_states="10-11", tasks="0-1", image_size=SIZE, render_size=64
        )
    )
    return out


@pytest.fixture(scope="module")
def ckpt(data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("model") / "tinyvla-smoke"
    return train(TrainArgs(data=data, out=out, epochs=1, batch_size=32, val_fraction=0.25))


def _env_obs(seed: int = 3):
    from sct_core.envs.factory import make_env

    env = make_env("embedded", "spatial", image_size=96)
    try:
        task = env.tasks()[1]
        return env.reset(task.task_id, seed), task
    finally:
        env.close()


def test_collect_writes_the_documented_dataset(data):
    info = json.loads((data / "meta" / "info.json").read_text())
    vla = info["vla_sct"]
    assert (vla["suite"], vla["image_size"], vla["policy"]) == ("spatial", SIZE, "scripted:expert")
    episodes = read_committed(data, info)
    failed = read_failures(data)
    assert sorted((e["task_index"], e["init_state"]) for e in episodes + failed) == [
        (0, 10),
        (0, 11),
        (1, 10),
        (1, 11),
    ]
    demos = load_demos(data, progress=False)
    assert len(demos) == sum(e["length"] for e in episodes) == info["total_frames"] > 0
    assert demos.images["agentview"].shape[1:] == demos.images["wrist"].shape[1:] == (SIZE, SIZE, 3)
    assert np.all(np.abs(demos.action[:, :6]) <= 1.0) and set(np.unique(demos.action[:, 6])) <= {-1.0, 1.0}


def _files(data: Path) -> dict[str, bytes]:
    return {str(p.relative_to(data)): p.read_bytes() for p in sorted(data.rglob("*")) if p.is_file()}


def test_collect_resumes_without_repeating_and_refuses_another_size(data, capsys):
    before = _files(data)
    collect(
        CollectArgs(
            out=data, suite="spatial", init_states="10-11", tasks="0-1", image_size=SIZE, render_size=64
        )
    )
    assert _files(data) == before  # every pair was done: nothing rerun, nothing rewritten
    with pytest.raises(DatasetError, match="image_size"):
        collect(
            CollectArgs(
                out=data, suite="spatial", init_states="12-12", tasks="0-0", image_size=48, render_size=64
            )
        )
    with pytest.raises(DatasetError, match="suite"):
        collect(
            CollectArgs(
                out=data, suite="object", init_states="12-12", tasks="0-0", image_size=SIZE, render_size=64
            )
        )


def test_action_tokens_follow_openvla_binning():
    stats = {"action": {"q01": [-1.0] * 6 + [0.0], "q99": [1.0] * 6 + [1.0], "mask": [True] * 6 + [False]}}
    env = np.array([[-1.0, -0.5, 0.0, 0.3, 0.999, 1.0, -1.0], [0.0] * 6 + [1.0]])
    j = action_token_index(env, stats)
    # token id = vocab - digitize(a); index j = 256 - digitize(a); gripper -1 (open) -> raw 1
    expected = 256 - np.digitize(np.r_[env[0, :6], 1.0], BINS)
    np.testing.assert_array_equal(j[0], expected)
    assert j[1, 6] == 256 - np.digitize(0.0, BINS)  # env +1 (close) -> raw 0


def test_chunks_repeat_the_last_action_at_the_episode_end(data):
    demos = load_demos(data, progress=False)
    idx = chunk_indices(demos, 8)
    ends = np.flatnonzero(np.diff(demos.episode_index) != 0)
    assert np.all(idx[ends] == ends[:, None])  # an episode's last frame only sees itself
    assert np.all(demos.episode_index[idx] == demos.episode_index[:, None])
    stats = norm_stats(demos, np.arange(len(demos)))
    assert stats["action"]["mask"] == [True] * 6 + [False] and len(stats["proprio"]["q01"]) == 8


def test_checkpoint_loads_identically_through_automodel_and_the_openvla_path(ckpt):
    obs, task = _env_obs()
    image, wrist = obs.images["agentview"], obs.images["wrist"]
    proprio = np.r_[obs.eef_pos, obs.eef_quat, obs.gripper]
    policy = OpenVLAPolicy(ckpt)
    ours = policy.predict_chunk(image, task.instruction, wrist_image=wrist, proprio=proprio)
    assert ours.shape == (8, 7)
    np.save(ckpt.parent / "inputs.npy", np.stack([image, wrist]))
    script = textwrap.dedent(
        f"""
        import json, numpy as np, torch
        from PIL import Image
        from transformers import AutoModel, PreTrainedTokenizerFast
        path = {str(ckpt)!r}
        model = AutoModel.from_pretrained(path, trust_remote_code=True).eval()
        tok = PreTrainedTokenizerFast.from_pretrained(path)
        ims = np.load({str(ckpt.parent / "inputs.npy")!r})
        small = [Image.fromarray(im).resize(({SIZE}, {SIZE}), Image.BICUBIC) for im in ims]
        px = np.concatenate([(np.asarray(p, np.float32) / 255.0 - 0.5) / 0.5 for p in small], -1)
        px = torch.from_numpy(px.transpose(2, 0, 1))[None]
        prompt = "In: What action should the robot take to {task.instruction.lower()}?\\nOut:"
        ids = tok(prompt, return_tensors="pt")
        out = model.predict_action(input_ids=ids["input_ids"], attention_mask=ids["attention_mask"],
            pixel_values=px.float(), proprio=torch.tensor([{list(proprio)}]).float())
        print(json.dumps(np.asarray(out).tolist()))
        """
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd="/")
    assert run.returncode == 0, run.stderr[-2000:]
    theirs = np.asarray(json.loads(run.stdout.strip().splitlines()[-1]))
    np.testing.assert_allclose(theirs, ours, atol=1e-6)


def test_policy_executes_chunks_open_loop_in_env_convention(ckpt):
    obs, task = _env_obs()
    policy = make_policy("tinyvla", None, checkpoint_dir=str(ckpt))
    assert policy.name == "tinyvla" and policy.open_loop_steps == 4
    calls = []
    original = policy.model.predict_action
    policy.model.predict_action = lambda **kw: calls.append(kw) or original(**kw)
    policy.reset(task, 0)
    actions = [policy.act(obs) for _ in range(6)]
    assert len(calls) == 2  # steps 0 and 4 ask the model
    assert calls[0]["pixel_values"].shape == (1, 6, SIZE, SIZE) and calls[0]["proprio"].shape == (1, 8)
    chunk = policy.predict_chunk(
        obs.images["agentview"],
        task.instruction,
        None,
        obs.images["wrist"],
        np.r_[obs.eef_pos, obs.eef_quat, obs.gripper],
    )
    np.testing.assert_allclose(np.stack(actions[:4])[:, :6], chunk[:4, :6])
    assert set(np.stack(actions)[:, 6]) <= {-1.0, 1.0}
    assert policy.features(obs).shape == (policy.feature_dim,)


def test_server_answers_a_plain_openvla_request_of_any_size(ckpt):
    policy = OpenVLAPolicy(ckpt)
    server = RunningServer(build_app(ServedOpenVLA(policy)))
    try:
        image = np.random.default_rng(0).integers(0, 255, (100, 130, 3), dtype=np.uint8)
        answer = httpx.post(
            server.url + "/act", content=encode_request(image, "pick up the bowl"), timeout=30
        )
        assert answer.status_code == 200, answer.text
        np.testing.assert_allclose(decode_answer(answer.text), policy.predict_raw(image, "pick up the bowl"))
        body = encode_request(image, "pick up the bowl")
        bad = body.replace(b'"instruction"', b'"proprio": [1, 2], "instruction"')
        assert httpx.post(server.url + "/act", content=bad, timeout=30).status_code == 422
    finally:
        server.stop()


def test_training_resumes_after_the_last_epoch_and_refuses_other_arguments(
    data, tmp_path, capsys, monkeypatch
):
    import sct_core.training.train as train_module

    args = dict(data=data, out=tmp_path / "m", epochs=2, batch_size=32, val_fraction=0.25)
    calls = []

    def crash_in_epoch_2(history, path):
        calls.append(len(history))
        if len(history) == 2:
            raise KeyboardInterrupt  # killed before epoch 2's state was saved

    monkeypatch.setattr(train_module, "record_history", crash_in_epoch_2)
    with pytest.raises(KeyboardInterrupt):
        train(TrainArgs(**args))
    first = json.loads((tmp_path / "m" / "history.json").read_text())
    monkeypatch.undo()
    train(TrainArgs(**args))
    assert "resuming" in capsys.readouterr().out
    history = json.loads((tmp_path / "m" / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2] and history[0] == first[0]
    assert (tmp_path / "m" / "loss_curve.png").stat().st_size > 0
    assert (tmp_path / "m" / "loss_curve.rrd").stat().st_size > 0
    with pytest.raises(ValueError, match="other arguments"):
        train(TrainArgs(**{**args, "lr": 5e-4}))


def _copy(data: Path, dest: Path) -> Path:
    shutil.copytree(data, dest)
    return dest


def test_bad_datasets_fail_with_one_clear_line(data, tmp_path):
    from sct_core.training.train import main

    with pytest.raises(DatasetError, match="not a vla-sct dataset"):
        load_demos(tmp_path)
    empty = _copy(data, tmp_path / "empty")
    shutil.rmtree(empty / "data")
    with pytest.raises(DatasetError, match="is empty"):
        load_demos(empty)
    corrupt = _copy(data, tmp_path / "corrupt")
    next((corrupt / "data").rglob("*.parquet")).write_bytes(b"not parquet at all")
    with pytest.raises(DatasetError, match="is corrupt"):
        load_demos(corrupt)
    mixed = _copy(data, tmp_path / "mixed")
    info = json.loads((mixed / "meta" / "info.json").read_text())
    info["vla_sct"]["image_size"] = 48
    (mixed / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match="mixed image sizes"):
        load_demos(mixed)
    assert main(["--data", str(corrupt), "--out", str(tmp_path / "never")], prog="vla-sct train") == 2
    assert not (tmp_path / "never").exists()


@pytest.mark.skipif(not tinyvla_checkpoint("spatial").is_dir(), reason="no shipped models/tinyvla-spatial")
def test_shipped_checkpoint_runs_a_real_episode():
    from sct_core.stack import PolicySpec, RunSpec, build_stack

    folder = tinyvla_checkpoint("spatial")
    assert sum(f.stat().st_size for f in folder.iterdir() if f.name != "train_state.pt") <= 20e6
    spec = RunSpec(
        suite="spatial", policy=PolicySpec(name="tinyvla"), modules="none", record="none", max_steps=60
    )
    with build_stack(spec) as stack:
        result = stack.episode(0, 0, seed=0).run()
    assert result.outcome in ("success", "failure"), result
    assert result.steps > 0


# --- saliency ---------------------------------------------------------------------------------------
def test_saliency_maps_per_camera_in_unit_range(ckpt):
    from sct_core.policies.saliency import action_saliency, overlay

    obs, task = _env_obs()
    policy = OpenVLAPolicy(ckpt)
    for method in ("gradient_x_input", "integrated_gradients"):
        maps = action_saliency(policy, obs, action_dim=2, method=method, steps=4)
        assert set(maps) == {"agentview", "wrist"}
        for m in maps.values():
            assert m.shape == (SIZE, SIZE) and m.min() >= 0 and m.max() == pytest.approx(1.0)
    drawn = overlay(obs.images["agentview"], maps["agentview"])
    assert drawn.shape == obs.images["agentview"].shape and drawn.dtype == np.uint8
    with pytest.raises(ValueError, match="action_dim"):
        action_saliency(policy, obs, action_dim=7)


def test_integrated_gradients_are_complete(ckpt):
    """IG's completeness axiom: attributions sum to E(x) - E(grey baseline)."""
    import torch

    from sct_core.policies.saliency import _expected_action, attribute

    obs, task = _env_obs()
    policy = OpenVLAPolicy(ckpt)
    attribution, _ = attribute(policy, obs, action_dim=0, method="integrated_gradients", steps=64)
    image, wrist, proprio = policy.observation_inputs(obs)
    inputs = policy.model_inputs(image, task.instruction, wrist, proprio)
    with torch.no_grad():
        x = inputs["pixel_values"]
        gap = float(
            _expected_action(policy.model, inputs, x, 0) - _expected_action(policy.model, inputs, 0 * x, 0)
        )
    assert abs(gap) > 1e-4  # the smoke model's action does depend on the image
    assert float(attribution.sum()) == pytest.approx(gap, rel=0.05, abs=1e-3)


@pytest.mark.parametrize("suite", ["spatial", "object", "goal", "long", "libero_spatial", "libero_object"])
def test_shipped_checkpoints_carry_the_current_model_code(suite):
    """A remote-code checkpoint loads its own copy of the model code (`save_pretrained` writes it):
    the shipped copies must be the package's, or `AutoModel` would run other code than the tests."""
    folder = tinyvla_checkpoint(suite)
    if not folder.is_dir():
        pytest.skip(f"no shipped {folder}")
    source = Path(__file__).resolve().parents[1] / "sct_core" / "policies" / "tinyvla"
    from sct_core.policies.tinyvla.checkpoint import REMOTE_CODE

    for name in REMOTE_CODE:
        assert (folder / name).read_text() == (source / name).read_text(), (
            f"{folder / name} differs from {source / name}: re-save the checkpoint (or retrain it)"
        )
