"""Process-wide settings every entry point applies in its `main()`, before the libraries that read
them are imported (nothing here runs at import time). A value the user set already wins.

- `MUJOCO_GL=egl`: offscreen rendering without a display (mujoco picks its GL backend on import).
- `OPENBLAS_NUM_THREADS=1`: per-step numpy work is small mat-vecs; BLAS threads only fight the
  renderer and the episode workers for cores (measured 10x slower mat-vecs on a loaded 2-core
  machine). Worker processes inherit it.
- `RUST_LOG`: episode files are written without rerun's chunk manifest
  (`sct_core/recording/recorder.py`), which rerun warns about on every save unless its log filter
  says otherwise; read once, when rerun is first imported.
- `SVT_LOG=1`: SVT-AV1 prints an info banner per encoder on stderr; errors still show.
"""

from __future__ import annotations

import os

DEFAULTS = {
    "MUJOCO_GL": "egl",
    "OPENBLAS_NUM_THREADS": "1",
    "RUST_LOG": "warn,re_log_encoding::rrd::file_sink=error",
    "SVT_LOG": "1",
}


def configure_process() -> None:
    """Apply `DEFAULTS` to `os.environ` where unset."""
    for key, value in DEFAULTS.items():
        os.environ.setdefault(key, value)
