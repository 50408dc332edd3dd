"""A disk cache of the 3-D view's converted meshes (issue 24 item 5): the glTF (GLB) payload of
every mesh node mjviser adds, kept in one `.npz` per display scene, named by
`app.display_scene.model_key` (the model's geometry, materials and textures, and the display
settings), so a second start on the same scene skips encoding them.

A file is trusted only when it names the key asked for and the format it was written in; anything
else (another key, an older format, a truncated or unreadable file) counts as a miss and is
rewritten after the next conversion. Files are written atomically (`sct_core.atomic`) and read
without pickle.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from sct_core.atomic import atomic_file

CACHE_FORMAT = 1


def default_cache_dir() -> Path:
    """~/.cache/vla-sct/display-scenes (XDG_CACHE_HOME respected)."""
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "vla-sct" / "display-scenes"


class DisplaySceneCache:
    """GLB payloads by scene node name, one file per display scene key in `directory`."""

    def __init__(self, directory: Path | None = None):
        self.directory = Path(directory) if directory is not None else default_cache_dir()

    def path(self, key: str) -> Path:
        return self.directory / f"scene-{key}.npz"

    def load(self, key: str) -> dict[str, tuple[bytes, int]] | None:
        """{node name: (GLB bytes, the converted mesh's vertex count)} stored for `key`, or None
        when there is no usable file for it (missing, unreadable, another key or format)."""
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as f:
                if int(f["format"]) != CACHE_FORMAT or str(f["key"]) != key:
                    return None
                names, vertices = [str(n) for n in f["names"]], f["vertices"]
                if len(vertices) != len(names):
                    return None
                return {n: (f[f"glb_{i}"].tobytes(), int(vertices[i])) for i, n in enumerate(names)}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            return None

    def save(self, key: str, glbs: dict[str, tuple[bytes, int]]) -> Path:
        """Store `glbs` (as `load` returns them) for `key`, replacing any file there atomically."""
        names = list(glbs)
        arrays = {f"glb_{i}": np.frombuffer(glbs[n][0], dtype=np.uint8) for i, n in enumerate(names)}
        path = self.path(key)
        with atomic_file(path) as f:
            np.savez(
                f,
                format=np.int64(CACHE_FORMAT),
                key=np.str_(key),
                names=np.array(names, dtype=np.str_),
                vertices=np.array([glbs[n][1] for n in names], dtype=np.int64),
                **arrays,
            )
        return path
