"""Reading a demonstration dataset (a LeRobotDataset v3.0, `sct_core.data.schema`) into arrays.

Frames come from decoding the mp4 files with PyAV, so training sees what a LeRobot user's loader
returns (H.264 4:4:4 CRF 0 differs from the rendered frames by at most 2 of 255). A folder in the
layout before v3.0 is converted once (`sct_core.data.convert`). Every way a folder can be
unusable ends in one `DatasetError` line naming the file and the problem: not a dataset, no
episodes, an unreadable parquet or video file, wrong columns, frames of another size than
`meta/info.json` says.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sct_core.data.schema import (
    ACTION_DIM,
    CAMERAS,
    CODEBASE_VERSION,
    DATA_COLUMNS,
    DATA_PATH,
    FAILED_PATH,
    INFO_PATH,
    OLD_FORMAT,
    STATE_DIM,
    TASKS_PATH,
    VIDEO_KEYS,
    VIDEO_PATH,
    DatasetError,
)


@dataclass
class Demos:
    """All frames of a dataset, concatenated episode after episode."""

    info: dict  # meta/info.json's "vla_sct" entry: suite, image_size, render_size, policy, ...
    instructions: dict[int, str]  # task_index -> instruction
    images: dict[str, np.ndarray]  # camera -> (N, H, W, 3) uint8
    state: np.ndarray  # (N, 8) float32
    action: np.ndarray  # (N, 7) float32
    task_index: np.ndarray  # (N,) int64
    episode_index: np.ndarray  # (N,) int64
    frame_index: np.ndarray  # (N,) int64

    def __len__(self) -> int:
        return len(self.action)

    def episodes(self) -> np.ndarray:
        return np.unique(self.episode_index)


def read_info(folder: str | Path, convert: bool = True) -> dict:
    """`meta/info.json` of a v3.0 dataset written by vla-sct (an old-layout folder is converted first)."""
    folder = Path(folder)
    path = folder / INFO_PATH
    if not path.is_file():
        raise DatasetError(
            f"{folder} is not a vla-sct dataset (no meta/info.json); make one with `vla-sct collect`"
        )
    try:
        info = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path} is corrupt: {exc}") from exc
    if info.get("format") == OLD_FORMAT and convert:
        from sct_core.data.convert import convert_old

        convert_old(folder)
        return read_info(folder, convert=False)
    if info.get("codebase_version") != CODEBASE_VERSION or "vla_sct" not in info:
        raise DatasetError(
            f"{path}: not a LeRobotDataset {CODEBASE_VERSION} written by `vla-sct collect` "
            f"(codebase_version {info.get('codebase_version')!r}, vla_sct entry "
            f"{'present' if 'vla_sct' in info else 'missing'})"
        )
    return info


def read_tasks(folder: Path) -> list[str]:
    import pyarrow.parquet as pq

    path = folder / TASKS_PATH
    try:
        table = pq.read_table(path)
        order = np.argsort(table.column("task_index").to_numpy())
        return [table.column("__index_level_0__").to_pylist()[i] for i in order]
    except Exception as exc:  # missing file, ArrowInvalid, KeyError
        raise DatasetError(f"{path} is missing or corrupt: {exc}") from exc


def read_failures(folder: Path) -> list[dict]:
    path = Path(folder) / FAILED_PATH
    if not path.is_file():
        return []
    lines = path.read_text().splitlines()
    out = []
    for i, line in enumerate(lines):
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            if i < len(lines) - 1:  # only the last line may be torn (killed while writing it)
                raise DatasetError(f"{path}: line {i + 1} is not JSON") from None
    return out


def _read_data(path: Path) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # ArrowInvalid, OSError: a corrupt or truncated file
        raise DatasetError(f"{path} is corrupt: {exc}") from exc
    missing = [c for c in DATA_COLUMNS if c not in table.column_names]
    if missing:
        raise DatasetError(f"{path} lacks column(s) {', '.join(missing)}")
    out = {c: np.asarray(table.column(c).to_pylist()) for c in DATA_COLUMNS}
    if out["observation.state"].shape[1:] != (STATE_DIM,) or out["action"].shape[1:] != (ACTION_DIM,):
        raise DatasetError(f"{path}: state/action rows must have {STATE_DIM}/{ACTION_DIM} values")
    if not (np.all(np.isfinite(out["observation.state"])) and np.all(np.isfinite(out["action"]))):
        raise DatasetError(f"{path}: non-finite state or action values")
    return out


def _select(episodes: list[dict], demos_per_task: int | None) -> list[dict]:
    if demos_per_task is None:
        return episodes
    count: dict[str, int] = {}
    kept = []
    for ep in episodes:  # collection order: task after task
        task = ep["tasks"][0]
        if count.get(task, 0) < demos_per_task:
            kept.append(ep)
            count[task] = count.get(task, 0) + 1
    return kept


def load_demos(folder: str | Path, demos_per_task: int | None = None, progress: bool = True) -> Demos:
    """Read the dataset `folder`; `demos_per_task` keeps the first N episodes of each task."""
    from sct_core.data.lerobot_v3 import read_committed
    from sct_core.data.videos import decode_mp4

    folder = Path(folder)
    info = read_info(folder)
    episodes = read_committed(folder, info)
    if not episodes or not (folder / "data").is_dir():
        raise DatasetError(f"{folder} is empty: no successful episodes under data/ (run `vla-sct collect`)")
    episodes = _select(episodes, demos_per_task)
    instructions = dict(enumerate(read_tasks(folder)))
    size, fps = int(info["vla_sct"]["image_size"]), int(info["fps"])
    for key in VIDEO_KEYS.values():
        shape = list(info["features"][key]["shape"])
        if shape != [size, size, 3]:
            raise DatasetError(
                f"{folder / INFO_PATH}: mixed image sizes: {key} is {shape[1]}x{shape[0]}, "
                f"vla_sct.image_size says {size}x{size}"
            )
    files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in episodes})
    if progress:
        from tqdm import tqdm

        files = tqdm(files, desc=f"load {folder.name}", unit="file", leave=False)
    parts = []
    for chunk, file in files:
        where = {"chunk_index": chunk, "file_index": file}
        path = folder / DATA_PATH.format(**where)
        data = _read_data(path)
        videos = {}
        for cam, key in VIDEO_KEYS.items():
            video = folder / VIDEO_PATH.format(video_key=key, **where)
            videos[cam] = decode_mp4(video, fps)
            if videos[cam].shape[1:] != (size, size, 3):
                raise DatasetError(
                    f"{video}: mixed image sizes: frames are {videos[cam].shape[2]}x{videos[cam].shape[1]}, "
                    f"meta/info.json says {size}x{size}"
                )
        for ep in episodes:
            if (ep["data/chunk_index"], ep["data/file_index"]) != (chunk, file):
                continue
            rows = np.flatnonzero(data["episode_index"] == ep["episode_index"])
            if len(rows) != ep["length"]:
                raise DatasetError(
                    f"{path}: episode {ep['episode_index']} has {len(rows)} rows, "
                    f"its episodes row says {ep['length']}"
                )
            part = {k: data[k][rows] for k in ("episode_index", "frame_index", "task_index")}
            part["state"] = data["observation.state"][rows].astype(np.float32)
            part["action"] = data["action"][rows].astype(np.float32)
            for cam, key in VIDEO_KEYS.items():
                first = round(ep[f"videos/{key}/from_timestamp"] * fps)
                if first + len(rows) > len(videos[cam]):
                    raise DatasetError(f"{video}: episode {ep['episode_index']} runs past the video's end")
                part[cam] = videos[cam][first : first + len(rows)]
            parts.append(part)
    unknown = sorted({int(t) for p in parts for t in p["task_index"]} - set(instructions))
    if unknown:
        raise DatasetError(f"{folder}: task_index {unknown} not in {TASKS_PATH}")
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return Demos(
        info={**info["vla_sct"]},
        instructions=instructions,
        images={c: cat[c] for c in CAMERAS},
        state=cat["state"],
        action=cat["action"],
        task_index=cat["task_index"].astype(np.int64),
        episode_index=cat["episode_index"].astype(np.int64),
        frame_index=cat["frame_index"].astype(np.int64),
    )


def describe(folder: str | Path) -> str:
    """One paragraph: suite, episodes attempted / successful, frames, image size, video codec."""
    info = read_info(folder, convert=False)
    vla = info["vla_sct"]
    failed = len(read_failures(Path(folder)))
    ok = int(info["total_episodes"])
    return (
        f"{folder}: suite {vla['suite']}, {ok}/{ok + failed} successful expert episodes, "
        f"{info['total_frames']} frames, {vla['image_size']}x{vla['image_size']} images "
        f"(rendered at {vla['render_size']}), LeRobotDataset {info['codebase_version']} "
        f"({vla['vcodec']} video, {info['fps']} fps)"
    )


def expert_table(folder: str | Path) -> str:
    """Markdown: the expert's success per task in this collection (committed episodes and
    `meta/failed_attempts.jsonl`), with the failed init states and the mean successful length."""
    from sct_core.data.lerobot_v3 import read_committed

    folder = Path(folder)
    rows = read_committed(folder, read_info(folder, convert=False))
    failed = read_failures(folder)
    tasks = sorted({int(r["task_index"]) for r in rows} | {int(r["task_index"]) for r in failed})
    lines = ["| task | success | mean steps to success | failed init states |", "|---:|---:|---:|---|"]
    for t in tasks:
        lengths = [int(r["length"]) for r in rows if int(r["task_index"]) == t]
        lost = sorted(int(r["init_state"]) for r in failed if int(r["task_index"]) == t)
        mean = f"{np.mean(lengths):.0f}" if lengths else "-"
        n = len(lengths) + len(lost)
        lines.append(f"| {t} | {len(lengths)}/{n} | {mean} | {', '.join(map(str, lost)) or '-'} |")
    n_ok, n_all = len(rows), len(rows) + len(failed)
    lines.append(f"\noverall: {n_ok}/{n_all} = {100 * n_ok / max(n_all, 1):.1f} %")
    return "\n".join(lines)
