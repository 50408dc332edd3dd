"""Test-wide settings: the entry points' process settings (headless EGL rendering, one BLAS
thread, rerun's log filter), no hub downloads, caches of this run only, deterministic hypothesis."""

import atexit
import os
import shutil
import tempfile

from hypothesis import settings

from sct_core.process_env import configure_process

configure_process()  # conftest is the tests' entry point: before any test module imports mujoco
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
# Caches the code writes (the app's converted 3-D scenes, ~/.cache/vla-sct) go to a folder of this
# run, not the user's: a test must neither read a cache an earlier run left nor leave one behind.
os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="vla-sct-test-cache-")
atexit.register(shutil.rmtree, os.environ["XDG_CACHE_HOME"], ignore_errors=True)

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("ci")


def pytest_report_header(config):
    """The host the suite ran on (CPU model, versions, commit): floats differ across CPUs, so a
    failure report says where it happened."""
    from sct_core.provenance import describe, host_provenance

    return f"vla-sct host: {describe(host_provenance())}"
