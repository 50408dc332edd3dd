"""The on-disk layout of a vla-sct demonstration dataset (LeRobotDataset v3-like, one suite each).

```
DIR/
  meta/info.json          format, version, suite, image sizes, cameras, fps, features (below)
  meta/tasks.jsonl        {"task_index", "task", "name"} per task of the suite (task = instruction)
  meta/episodes.jsonl     {"episode_index", "task_index", "init_state", "length", "success", "seed"}
                          one line per attempted (task, init state), failures included, so that a
                          resumed collection neither repeats nor retries them
  data/chunk-000/episode_{task:03d}_{state:03d}.parquet   one row per control step (successes only)
```

Columns of an episode file (LeRobot's names where LeRobot has one):

- `episode_index`, `frame_index`, `task_index`, `init_state` (int64): ids; `frame_index` counts
  control steps from 0.
- `timestamp` (float32): `frame_index * control_dt` in seconds.
- `observation.images.agentview`, `observation.images.wrist` (binary): PNG, `image_size`² RGB,
  rendered at `render_size`² and resized (bicubic) as OpenVLA's processor will resize it.
- `observation.state` (list<float32>[8]): eef position (3, m), eef quaternion (4, wxyz), gripper
  opening (1: 1 open .. 0 closed); the observation the action was chosen from.
- `action` (list<float32>[7]): the expert's env action: Δxyz, Δrpy in [-1, 1], gripper -1 open /
  +1 close.
- `next.done` (bool): true on the step after which the goal held (the episode's last row).
"""

from __future__ import annotations

FORMAT = "vla-sct-demos"
VERSION = 1
CAMERAS = ("agentview", "wrist")
STATE_DIM = 8
ACTION_DIM = 7
IMAGE_COLUMNS = {c: f"observation.images.{c}" for c in CAMERAS}
COLUMNS = (
    "episode_index",
    "frame_index",
    "task_index",
    "init_state",
    "timestamp",
    *IMAGE_COLUMNS.values(),
    "observation.state",
    "action",
    "next.done",
)


class DatasetError(ValueError):
    """A dataset folder that is missing, empty, mixed or corrupt (the message says which)."""


def episode_file(task_index: int, init_state: int) -> str:
    return f"data/chunk-000/episode_{task_index:03d}_{init_state:03d}.parquet"
