"""`vla-sct collect` writes a LeRobotDataset v3.0 that LeRobot's own loader opens, and that
`vla-sct train` reads back (issue 23, item 6).

A tiny set (3 episodes, 2 per file, 32² images) is checked against the fields LeRobot's v3.0 code
reads (`lerobot_dataset.py`, `utils.py`, release 0.4.4), decoded and compared with the rendered
frames, trained on for one epoch, collected again through an interruption, converted from the old
layout, and opened by `scripts/check_lerobot_dataset.sh` (LeRobot in a side venv built from PyPI;
skipped, saying so, where it cannot be built).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import socket
import subprocess
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

import sct_core.data.collect as collect_module
import sct_core.data.expert_rollout as expert_rollout
from sct_core.data.collect import CollectArgs, collect, rollout
from sct_core.data.dataset import expert_table, load_demos, read_failures, read_tasks
from sct_core.data.lerobot_v3 import DatasetWriter, read_committed
from sct_core.data.schema import VIDEO_KEYS, DatasetError

ROOT = Path(__file__).resolve().parents[1]
SIZE, RENDER = 32, 64
ARGS = dict(suite="spatial", tasks="0-0", init_states="10-12", image_size=SIZE, render_size=RENDER)
LEROBOT_EPISODE_FIELDS = {  # what LeRobotDataset / LeRobotDatasetMetadata read from an episodes row
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "dataset_from_index",
    "dataset_to_index",
    "meta/episodes/chunk_index",
    "meta/episodes/file_index",
    *(
        f"videos/{k}/{f}"
        for k in VIDEO_KEYS.values()
        for f in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
    ),
}
STATS = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lerobot") / "spatial"
    collect(CollectArgs(out=out, episodes_per_file=2, **ARGS))
    return out


def _info(folder: Path) -> dict:
    return json.loads((folder / "meta" / "info.json").read_text())


def test_info_json_has_lerobots_v3_fields(data):
    info = _info(data)
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20
    assert (info["total_episodes"], info["total_tasks"], info["chunks_size"]) == (3, 8, 1000)
    assert (info["data_files_size_in_mb"], info["video_files_size_in_mb"]) == (100, 200)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert info["splits"] == {"train": "0:3"}
    feats = info["features"]
    assert list(feats)[-5:] == ["timestamp", "frame_index", "episode_index", "index", "task_index"]
    for key in ("frame_index", "episode_index", "index", "task_index"):
        assert feats[key] == {"dtype": "int64", "shape": [1], "names": None}
    assert feats["timestamp"]["dtype"] == "float32"
    assert feats["observation.state"]["shape"] == [8] and len(feats["observation.state"]["names"]) == 8
    assert feats["action"] == {"dtype": "float32", "shape": [7], "names": feats["action"]["names"]}
    for key in VIDEO_KEYS.values():
        ft = feats[key]
        assert (ft["dtype"], ft["shape"], ft["names"]) == (
            "video",
            [SIZE, SIZE, 3],
            ["height", "width", "channels"],
        )
        assert ft["info"]["video.codec"] == "h264" and ft["info"]["video.pix_fmt"] == "yuv444p"
        assert (ft["info"]["video.fps"], ft["info"]["video.height"]) == (20, SIZE)


def test_files_sit_where_the_templates_and_episode_rows_say(data):
    info = _info(data)
    rows = read_committed(data, info)
    assert [r["episode_index"] for r in rows] == [0, 1, 2]
    assert [r["init_state"] for r in rows] == [10, 11, 12] and all(
        r["tasks"] == [read_tasks(data)[0]] for r in rows
    )
    assert [r["data/file_index"] for r in rows] == [0, 0, 1]  # 2 episodes per file
    assert all(LEROBOT_EPISODE_FIELDS <= set(r) for r in rows)
    assert {c.split("/")[1] for r in rows for c in r if c.startswith("stats/")} == set(info["features"])
    ends = np.cumsum([r["length"] for r in rows])
    assert [r["dataset_from_index"] for r in rows] == [0, *ends[:-1]] and rows[-1][
        "dataset_to_index"
    ] == ends[-1]
    assert ends[-1] == info["total_frames"]
    for key in VIDEO_KEYS.values():  # video times run on within a file, from 0 in the next
        assert rows[0][f"videos/{key}/from_timestamp"] == 0.0
        assert rows[1][f"videos/{key}/from_timestamp"] == pytest.approx(rows[0]["length"] / 20)
        assert rows[1][f"videos/{key}/to_timestamp"] == pytest.approx(
            (rows[0]["length"] + rows[1]["length"]) / 20
        )
        assert rows[2][f"videos/{key}/from_timestamp"] == 0.0
    expected = {"meta/info.json", "meta/stats.json", "meta/tasks.parquet"}
    for n in (0, 1):
        expected |= {f"data/chunk-000/file-{n:03d}.parquet", f"meta/episodes/chunk-000/file-{n:03d}.parquet"}
        expected |= {f"videos/{k}/chunk-000/file-{n:03d}.mp4" for k in VIDEO_KEYS.values()}
    assert {str(p.relative_to(data)) for p in data.rglob("*") if p.is_file()} == expected


def test_data_tasks_and_stats_files_have_lerobots_schema(data):
    info = _info(data)
    table = pq.read_table(data / "data" / "chunk-000" / "file-000.parquet")
    non_video = [k for k, ft in info["features"].items() if ft["dtype"] != "video"]
    assert table.column_names == non_video
    assert table.schema.field("observation.state").type == pa.list_(pa.float32(), 8)
    assert table.schema.field("next.done").type == pa.bool_()
    assert json.loads(table.schema.metadata[b"huggingface"])["info"]["features"]["action"]["length"] == 7
    both = pa.concat_tables([table, pq.read_table(data / "data" / "chunk-000" / "file-001.parquet")])
    assert both.column("index").to_pylist() == list(range(info["total_frames"]))
    ts, fi = both.column("timestamp").to_numpy(), both.column("frame_index").to_numpy()
    np.testing.assert_allclose(ts, fi / 20, atol=1e-6)
    assert both.column("next.done").to_pylist().count(True) == 3
    tasks = pq.read_table(data / "meta" / "tasks.parquet")
    assert tasks.column("task_index").to_pylist() == list(range(8))
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    stats = json.loads((data / "meta" / "stats.json").read_text())
    assert set(stats) == set(info["features"]) and all(set(s) == STATS for s in stats.values())
    image = {k: np.asarray(v) for k, v in stats["observation.images.agentview"].items()}
    assert image["mean"].shape == (3, 1, 1) and 0 <= image["min"].min() <= image["max"].max() <= 1
    assert stats["index"]["count"] == [info["total_frames"]] and stats["index"]["max"] == [
        info["total_frames"] - 1
    ]
    assert (
        stats["action"]["min"][6] == -1.0 and stats["action"]["max"][6] == 1.0
    )  # the gripper opened and closed


def test_decoded_frames_are_the_rendered_ones_within_two_levels(data):
    """H.264 4:4:4 at CRF 0: `vla-sct train` decodes the rendered frames up to the colour conversion."""
    from sct_core.envs.factory import make_env
    from sct_core.policies.scripted import ScriptedPolicy, ScriptedPolicyConfig

    demos = load_demos(data, progress=False)
    row = read_committed(data, _info(data))[1]  # the second episode of the first file
    env = make_env("embedded", "spatial", image_size=RENDER, cameras=("agentview", "wrist"))
    try:
        task = env.tasks()[0]
        policy = ScriptedPolicy(env.action_spec, ScriptedPolicyConfig.expert())
        again = rollout(env, policy, task, row["init_state"], row["seed"], SIZE)
    finally:
        env.close()
    frames = demos.episode_index == 1
    np.testing.assert_array_equal(demos.action[frames], again["action"])
    for cam in ("agentview", "wrist"):
        diff = np.abs(demos.images[cam][frames].astype(int) - again["images"][cam])
        assert diff.max() <= 2 and diff.mean() < 0.5, (cam, diff.max(), diff.mean())


def test_train_reads_the_dataset(data, tmp_path):
    from sct_core.training.train import TrainArgs, train

    out = train(TrainArgs(data=data, out=tmp_path / "m", epochs=1, batch_size=32, val_fraction=0.34))
    history = json.loads((out / "history.json").read_text())
    assert len(history) == 1 and np.isfinite(history[0]["train_loss"]) and np.isfinite(history[0]["val_loss"])
    config = json.loads((out / "config.json").read_text())
    assert config["image_size"] == SIZE and "embedded_spatial" in config["norm_stats"]


def test_an_interrupted_collection_resumes_to_the_same_dataset(data, tmp_path, monkeypatch):
    out, calls = tmp_path / "resumed", []
    real = expert_rollout.rollout

    def killed_on_the_second(*args):
        calls.append(args[3])
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(expert_rollout, "rollout", killed_on_the_second)
    with pytest.raises(KeyboardInterrupt):
        collect(CollectArgs(out=out, episodes_per_file=2, **ARGS))
    assert _info(out)["total_episodes"] == 1  # the finished episode was committed on the way out
    monkeypatch.undo()
    # a commit killed half-way leaves files past the committed ones: the next run removes them
    stray = out / "data" / "chunk-000" / "file-001.parquet"
    stray.write_bytes(b"half a parquet file")
    (out / "videos" / VIDEO_KEYS["wrist"] / "chunk-000" / ".file-001.mp4.tmp").write_bytes(b"x")
    collect(CollectArgs(out=out, episodes_per_file=2, **ARGS))
    info, rows = _info(out), read_committed(out, _info(out))
    assert [r["init_state"] for r in rows] == [10, 11, 12] and [r["data/file_index"] for r in rows] == [
        0,
        1,
        1,
    ]
    assert not list(out.rglob("*.tmp"))
    ours, fresh = load_demos(out, progress=False), load_demos(data, progress=False)
    assert info["total_frames"] == _info(data)["total_frames"]
    np.testing.assert_array_equal(ours.action, fresh.action)
    np.testing.assert_array_equal(ours.images["wrist"], fresh.images["wrist"])
    assert (
        json.loads((out / "meta" / "stats.json").read_text()).keys()
        == json.loads((data / "meta" / "stats.json").read_text()).keys()
    )


def test_two_workers_collect_the_same_dataset_as_one(data, tmp_path):
    out = tmp_path / "two-workers"
    collect(CollectArgs(out=out, episodes_per_file=2, workers=2, **ARGS))
    rows, fresh_rows = read_committed(out, _info(out)), read_committed(data, _info(data))
    assert [(r["task_index"], r["init_state"]) for r in rows] == [
        (r["task_index"], r["init_state"]) for r in fresh_rows
    ]
    ours, fresh = load_demos(out, progress=False), load_demos(data, progress=False)
    np.testing.assert_array_equal(ours.action, fresh.action)
    np.testing.assert_array_equal(ours.images["agentview"], fresh.images["agentview"])


def test_sigterm_keeps_the_finished_episodes_and_a_rerun_resumes(tmp_path):
    out = tmp_path / "terminated"
    cmd = [str(ROOT / ".venv" / "bin" / "vla-sct"), "collect", "--out", str(out), "--tasks", "0-0"]
    cmd += ["--init-states", "10-29", "--image-size", str(SIZE), "--render-size", str(RENDER)]
    cmd += ["--episodes-per-file", "50"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    seen = ""
    while "ok=1" not in seen:  # the progress bar: one episode is finished (none committed yet)
        char = proc.stderr.read(1)
        assert char, seen
        seen += char
    proc.send_signal(signal.SIGTERM)
    err = seen + proc.communicate(timeout=60)[1]
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "stopped by SIGTERM" in err
    kept = _info(out)["total_episodes"]
    assert 1 <= kept < 20  # what finished before the signal was committed though no file was full
    subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
    tried = [r["init_state"] for r in read_committed(out, _info(out))]
    tried += [r["init_state"] for r in read_failures(out)]  # an expert failure is not run again either
    assert sorted(tried) == list(range(10, 30))  # each state exactly once


def test_the_expert_table_counts_committed_episodes_and_failures(data, tmp_path):
    folder = tmp_path / "copy"
    shutil.copytree(data, folder)
    before = read_failures(folder)
    collect_module.append_failure(folder, {"task_index": 0, "init_state": 99, "seed": 0})
    ok = _info(folder)["total_episodes"]
    lengths = [r["length"] for r in read_committed(folder, _info(folder))]
    row = expert_table(folder).splitlines()[2]
    lost = ", ".join(str(s) for s in sorted([r["init_state"] for r in before] + [99]))
    assert row == f"| 0 | {ok}/{ok + len(before) + 1} | {np.mean(lengths):.0f} | {lost} |"


def _old_layout(folder: Path, frames: int = 5) -> dict:
    """A folder in the layout before v3.0 (what the previous `vla-sct collect` wrote)."""
    rng = np.random.default_rng(0)
    images = {
        c: rng.integers(0, 256, (frames, SIZE, SIZE, 3), dtype=np.uint8) for c in ("agentview", "wrist")
    }
    state, action = rng.normal(size=(frames, 8)).astype(np.float32), rng.uniform(-1, 1, (frames, 7))
    action = action.astype(np.float32)

    def png(a):
        buf = io.BytesIO()
        Image.fromarray(a).save(buf, format="PNG")
        return buf.getvalue()

    (folder / "meta").mkdir(parents=True)
    (folder / "data" / "chunk-000").mkdir(parents=True)
    info = {
        "format": "vla-sct-demos",
        "version": 1,
        "suite": "spatial",
        "image_size": SIZE,
        "render_size": RENDER,
    }
    (folder / "meta" / "info.json").write_text(
        json.dumps({**info, "fps": 20, "cameras": ["agentview", "wrist"]})
    )
    (folder / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "pick it up"}) + "\n")
    lines = [{"task_index": 0, "init_state": s, "success": s == 3, "seed": s, "length": 0} for s in (3, 4)]
    (folder / "meta" / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    table = {
        "episode_index": [3] * frames,
        "frame_index": list(range(frames)),
        "task_index": [0] * frames,
        "init_state": [3] * frames,
        "timestamp": [i * 0.05 for i in range(frames)],
        **{f"observation.images.{c}": [png(a) for a in v] for c, v in images.items()},
        "observation.state": state.tolist(),
        "action": action.tolist(),
        "next.done": [i == frames - 1 for i in range(frames)],
    }
    pq.write_table(pa.table(table), folder / "data" / "chunk-000" / "episode_000_003.parquet")
    return {"images": images, "state": state, "action": action}


def test_an_old_layout_folder_is_converted_once(tmp_path, capsys):
    folder = tmp_path / "old"
    original = _old_layout(folder)
    with pytest.raises(DatasetError, match="python -m sct_core.data.convert"):
        collect(CollectArgs(out=folder, **ARGS))
    demos = load_demos(folder, progress=False)
    said = capsys.readouterr().out
    assert "converting" in said and f"{folder}.v1" in said
    assert (tmp_path / "old.v1" / "data" / "chunk-000" / "episode_000_003.parquet").is_file()  # kept
    np.testing.assert_array_equal(demos.action, original["action"])
    np.testing.assert_array_equal(demos.state, original["state"])
    for cam in ("agentview", "wrist"):  # noise images: the hardest case for the codec's colour conversion
        assert np.abs(demos.images[cam].astype(int) - original["images"][cam]).max() <= 2
    assert demos.instructions == {0: "pick it up"} and demos.info["converted_from"] == "vla-sct-demos v1"
    failed = [json.loads(x) for x in (folder / "meta" / "failed_attempts.jsonl").read_text().splitlines()]
    assert [(r["task_index"], r["init_state"]) for r in failed] == [(0, 4)]
    load_demos(folder, progress=False)
    assert "converting" not in capsys.readouterr().out  # once


def test_a_writer_refuses_frames_of_another_size(tmp_path, data):
    shutil.copytree(data, tmp_path / "copy")
    writer = DatasetWriter(tmp_path / "copy", _info(data), read_tasks(data), "h264")
    bad = {c: np.zeros((2, SIZE + 2, SIZE + 2, 3), np.uint8) for c in ("agentview", "wrist")}
    with pytest.raises(ValueError, match="frames must be uint8"):
        writer.add_episode(bad, np.zeros((2, 8)), np.zeros((2, 7)), 0, {})
    writer.abort()
    assert not list((tmp_path / "copy").rglob("*.tmp"))


# --- LeRobot's own loader ---------------------------------------------------------------------------
def _pypi_reachable() -> bool:
    try:
        socket.create_connection(("pypi.org", 443), timeout=5).close()
        return True
    except OSError:
        return False


def test_lerobots_own_loader_opens_it_and_returns_our_frames(data, tmp_path):
    venv = Path(os.environ.get("LEROBOT_CHECK_VENV", ROOT / ".cache" / "lerobot-check-venv"))
    if not (venv / ".ready").is_file() and not _pypi_reachable():
        pytest.skip(
            f"LeRobot's loader did NOT run: its side venv ({venv}) is not built and PyPI is unreachable"
        )
    dump = tmp_path / "frames.npz"
    run = subprocess.run(
        [str(ROOT / "scripts" / "check_lerobot_dataset.sh"), str(data), "--dump", str(dump)],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    if run.returncode == 3:
        pytest.skip(f"LeRobot's loader did NOT run: its side venv could not be built: {run.stderr[-500:]}")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "episodes: 3, frames: " in run.stdout and "decode: OK" in run.stdout
    assert "observation.images.wrist: torch.float32 (3, 32, 32)" in run.stdout
    demos = load_demos(data, progress=False)
    theirs = np.load(dump)
    assert len(theirs.files) == 3 * 2 * 2  # first and last frame of each episode, both cameras
    for name in theirs.files:
        key, index = name.rsplit("/", 1)
        ours = demos.images[key.rsplit(".", 1)[1]][int(index)]
        assert np.abs(theirs[name].astype(int) - ours).max() <= 1, name  # same frame (FFmpeg versions differ)
