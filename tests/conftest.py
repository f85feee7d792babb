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


@pytest.fixture(scope="module")
def one_torch_thread():
    """Torch on one thread for a module: two threads on this shared 2-core machine are many times slower."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def two_joints(scene, shift_mm: float = 400.0):
    """The scene's joint and a copy of it ``shift_mm`` along its plate: points, labels (the first
    joint's true labels, the copy background: a further joint the network missed) and the copy's
    end-face centre."""
    n = np.asarray(scene["normal"], float)
    u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    pts = scene["points"]
    return (np.vstack([pts, pts + shift_mm * u]), np.r_[scene["labels"], np.zeros(len(pts), np.uint8)],
            np.asarray(scene["center_mm"]) + shift_mm * u)
