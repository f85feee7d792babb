"""Model-based baselines of the paper's §3.6: importing this package registers their methods.

``fpfh-ransac`` and ``fpfh-icp`` (Open3D FPFH + RANSAC, then point-to-plane ICP) and ``ppf``
(Drost point-pair features, OpenCV contrib) register a pin + lug-plate model sampled from
nominal dimensions (``LocateOptions.model_dims_mm``, default 60:35) to the segmented cloud.
"""

from . import fpfh, ppf  # noqa: F401  (register fpfh-ransac, fpfh-icp, ppf)
from .model import DEFAULT_DIMS_MM, PinModel, make_model  # noqa: F401
