import numpy as np
import pytest

from pinpose.testing import analytic_scene


@pytest.fixture(scope="session")
def scene():
    """A plate + pin seen nearly head-on (analytic ray casting, 0.3 mm noise)."""
    return analytic_scene(seed=11, tilt_deg=(4.0, -3.0, 25.0), noise_mm=0.3, width=480, height=360)


def angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))
