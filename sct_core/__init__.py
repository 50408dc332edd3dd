"""vla-sct core: the VLA-SCT algorithms, the control loop, environments, policies, evaluation and
recording. Nothing in this package imports a UI library."""

__version__ = "0.1.0"
