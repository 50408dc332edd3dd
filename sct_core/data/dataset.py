"""Reading a demonstration dataset (layout: `sct_core.data.schema`) into arrays, with checks.

Every way a folder can be unusable ends in one `DatasetError` line naming the file and the problem:
not a dataset, no successful episodes, an unreadable parquet file, wrong columns, an image that
does not decode or has another size than `meta/info.json` says.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from sct_core.data.schema import CAMERAS, COLUMNS, FORMAT, IMAGE_COLUMNS, VERSION, DatasetError


@dataclass
class Demos:
    """All frames of a dataset, concatenated episode after episode."""

    info: dict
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


def read_info(folder: str | Path) -> dict:
    folder = Path(folder)
    path = folder / "meta" / "info.json"
    if not path.is_file():
        raise DatasetError(
            f"{folder} is not a vla-sct dataset (no meta/info.json); make one with `vla-sct collect`"
        )
    try:
        info = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path} is corrupt: {exc}") from exc
    if info.get("format") != FORMAT or info.get("version") != VERSION:
        raise DatasetError(
            f"{path}: format {info.get('format')!r} v{info.get('version')!r}, expected {FORMAT!r} v{VERSION}"
        )
    return info


def episode_files(folder: str | Path) -> list[Path]:
    return sorted((Path(folder) / "data").glob("chunk-*/episode_*.parquet"))


def _decode(blob: bytes, size: int, where: str) -> np.ndarray:
    try:
        image = np.asarray(Image.open(io.BytesIO(blob)).convert("RGB"))
    except Exception as exc:  # PIL raises several types for a bad PNG
        raise DatasetError(f"{where}: an image does not decode ({exc})") from exc
    if image.shape != (size, size, 3):
        raise DatasetError(
            f"{where}: mixed image sizes: an image is {image.shape[1]}x{image.shape[0]}, "
            f"meta/info.json says {size}x{size}"
        )
    return image


def _read_episode(path: Path, size: int) -> dict:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # ArrowInvalid, OSError: both mean a corrupt or truncated file
        raise DatasetError(f"{path} is corrupt: {exc}") from exc
    missing = [c for c in COLUMNS if c not in table.column_names]
    if missing:
        raise DatasetError(f"{path} lacks column(s) {', '.join(missing)}")
    if table.num_rows == 0:
        raise DatasetError(f"{path} has no rows")
    cols = table.to_pydict()
    out = {k: np.asarray(cols[k]) for k in ("episode_index", "frame_index", "task_index")}
    out["state"] = np.asarray(cols["observation.state"], np.float32)
    out["action"] = np.asarray(cols["action"], np.float32)
    if out["state"].shape != (table.num_rows, 8) or out["action"].shape != (table.num_rows, 7):
        raise DatasetError(f"{path}: state/action rows must have 8/7 values")
    if not (np.all(np.isfinite(out["state"])) and np.all(np.isfinite(out["action"]))):
        raise DatasetError(f"{path}: non-finite state or action values")
    for cam, col in IMAGE_COLUMNS.items():
        out[cam] = np.stack([_decode(b, size, str(path)) for b in cols[col]])
    return out


def load_demos(folder: str | Path, demos_per_task: int | None = None, progress: bool = True) -> Demos:
    """Read the dataset `folder`; `demos_per_task` keeps the first N episodes of each task."""
    info = read_info(folder)
    files = episode_files(folder)
    if not files:
        raise DatasetError(f"{folder} is empty: no successful episodes under data/ (run `vla-sct collect`)")
    if demos_per_task is not None:
        kept, count = [], {}
        for f in files:  # episode_TTT_SSS.parquet: sorted by task then state
            task = f.stem.split("_")[1]
            if count.get(task, 0) < demos_per_task:
                kept.append(f)
                count[task] = count.get(task, 0) + 1
        files = kept
    tasks_path = Path(folder) / "meta" / "tasks.jsonl"
    try:
        rows = [json.loads(line) for line in tasks_path.read_text().splitlines() if line.strip()]
        instructions = {int(r["task_index"]): str(r["task"]) for r in rows}
    except (OSError, json.JSONDecodeError, KeyError) as exc:
        raise DatasetError(f"{tasks_path} is missing or corrupt: {exc}") from exc
    if progress:
        from tqdm import tqdm

        files = tqdm(files, desc=f"load {Path(folder).name}", unit="episode", leave=False)
    parts = [_read_episode(f, int(info["image_size"])) for f in files]
    unknown = sorted({int(t) for p in parts for t in p["task_index"]} - set(instructions))
    if unknown:
        raise DatasetError(f"{folder}: task_index {unknown} not in meta/tasks.jsonl")
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return Demos(
        info=info,
        instructions=instructions,
        images={c: cat[c] for c in CAMERAS},
        state=cat["state"],
        action=cat["action"],
        task_index=cat["task_index"],
        episode_index=cat["episode_index"],
        frame_index=cat["frame_index"],
    )


def describe(folder: str | Path) -> str:
    """One paragraph: suite, episodes attempted / successful, frames, image size."""
    info = read_info(folder)
    log = Path(folder) / "meta" / "episodes.jsonl"
    rows = (
        [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.is_file() else []
    )
    ok = [r for r in rows if r["success"]]
    frames = sum(r["length"] for r in ok)
    return (
        f"{folder}: suite {info['suite']}, {len(ok)}/{len(rows)} successful expert episodes, "
        f"{frames} frames, {info['image_size']}x{info['image_size']} images "
        f"(rendered at {info['render_size']})"
    )
