"""vla-sct core: the VLA-SCT algorithms, the control loop, environments, policies, evaluation and
recording. Nothing in this package imports a UI library."""

import os

# Episode files are written without rerun's chunk manifest (see sct_core/recording/recorder.py);
# rerun warns about that on every save unless its log filter says otherwise. Read once, when
# rerun is first imported, so it is set here; a RUST_LOG of the user's own wins.
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")

__version__ = "0.1.0"
