"""vla-sct core: the VLA-SCT algorithms, the control loop, environments, policies, evaluation and
recording. Nothing in this package imports a UI library."""

# Process settings (MUJOCO_GL, RUST_LOG, ...) are applied by each entry point: sct_core.process_env.

__version__ = "0.1.0"
