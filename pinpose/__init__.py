"""pinpose: the pose of derrick pin end faces from one structured-light point cloud.

>>> import pinpose
>>> result = pinpose.locate(points_mm, segmentation="none", pin_range_mm=(25, 45))
>>> result.pins[0].center_mm, result.pins[0].euler_deg
"""

from .errors import PinposeError
from .io import Cloud, load_cloud
from .options import LocateOptions
from .pipeline import METHODS, locate, register_method
from .pose import LocateResult, PinPose

__version__ = "0.1.0"
__all__ = ["locate", "load_cloud", "Cloud", "LocateOptions", "LocateResult", "PinPose", "PinposeError",
           "METHODS", "register_method", "__version__"]
