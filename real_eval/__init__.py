"""Bridge-format (128x128) data, replay on the simulated WidowX 250, and offline real-data evaluation.

Depends on `crl` (dataset format, policies) and `tasks` (the simulated arm); neither depends on it.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco
