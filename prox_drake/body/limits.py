"""Joint limits per active joint, in each joint's local axes (placeholder, refined below)."""

from __future__ import annotations

import numpy as np


def anny_joint_limits(model) -> dict[str, np.ndarray]:
    return {}
