"""Shared test settings: headless rendering, one torch thread, quiet third-party warnings."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

try:  # torch is optional for the env tests
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass
