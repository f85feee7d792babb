"""Synthetic structured-light scenes of derrick pin joints with exact ground truth.

``make_scene(seed, conditions=None, camera=None)`` draws and renders one scene;
``write_dataset(out, n, seed, ...)`` writes a dataset in the layout of docs/CONTRACTS.md.
Open3D is imported only when a scene is rendered.
"""

from .damage import TAGS, parse_conditions
from .scene import Scene, make_scene
from .sensor import PRESETS, RANDOM_PRESETS


def write_dataset(*args, **kwargs):
    """See :func:`pinpose.synth.dataset.write_dataset`."""
    from .dataset import write_dataset as _w

    return _w(*args, **kwargs)


__all__ = ["TAGS", "PRESETS", "RANDOM_PRESETS", "Scene", "make_scene", "parse_conditions", "write_dataset"]
