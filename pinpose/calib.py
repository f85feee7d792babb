"""Hand-eye calibration (camera ↔ robot) and robot-pose helpers. Units: mm and degrees.

Conventions
-----------
A robot pose ``(x, y, z, rx, ry, rz)`` is the flange (gripper) in the robot base frame,
``T_base_gripper``: translation in mm, rotation as Euler angles in degrees under a SciPy sequence
string (``"xyz"`` extrinsic, ``"XYZ"`` / ``"ZYX"`` intrinsic, ...; robot vendors differ) or
``"rotvec"`` for a rotation vector in degrees (axis × angle). A target pose is the calibration
target in the camera frame, ``T_cam_target``, in the same format.

``setup="eye-in-hand"`` (camera on the flange, target fixed in the cell) recovers
``T_gripper_cam`` (camera → flange); the camera → base transform of one shot is then
``T_base_gripper(robot pose) @ T_gripper_cam`` (:func:`base_from_camera_with_robot_pose`).
``setup="eye-to-hand"`` (camera fixed, target on the flange) recovers ``T_base_cam``
directly: that is the ``--base-from-camera`` matrix.

The JSON written by :func:`save_hand_eye` is ``{"matrix": 4x4, "setup": ..., "method": ...,
"euler": ..., "residuals": [...], ...}``; ``matrix`` is the one key readers need.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import PinposeError

POSE_HEADER = ("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")
HAND_EYE_METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")
ROBOT_WORLD_METHODS = ("shah", "li")
METHODS = HAND_EYE_METHODS + ROBOT_WORLD_METHODS
SETUPS = ("eye-in-hand", "eye-to-hand")

#: Motions rotating by less than this are not used to judge the rotation axes.
MIN_MOTION_DEG = 2.0
#: Two motion axes closer than this (either sign) count as parallel.
MIN_AXIS_ANGLE_DEG = 5.0


# --------------------------------------------------------------------------- poses


def check_euler(euler: str) -> str:
    """Validate a SciPy Euler sequence string (or ``"rotvec"``); ``BAD_ARGUMENT`` otherwise."""
    if euler == "rotvec":
        return euler
    ok = (
        isinstance(euler, str)
        and len(euler) == 3
        and (set(euler) <= set("xyz") or set(euler) <= set("XYZ"))
        and euler[0] != euler[1]
        and euler[1] != euler[2]
    )
    if not ok:
        raise PinposeError(
            "BAD_ARGUMENT",
            f"--euler must be a SciPy sequence of three axes, all lower case (extrinsic, e.g. xyz) or all "
            f"upper case (intrinsic, e.g. ZYX), no axis twice in a row, or 'rotvec'; got {euler!r}",
        )
    return euler


def rotation_from_angles(angles_deg: Sequence[float], euler: str = "xyz") -> np.ndarray:
    """3×3 rotation from three angles in degrees under ``euler`` (a SciPy sequence or ``"rotvec"``)."""
    check_euler(euler)
    a = np.asarray(angles_deg, dtype=float)
    if euler == "rotvec":
        return Rotation.from_rotvec(np.deg2rad(a)).as_matrix()
    return Rotation.from_euler(euler, a, degrees=True).as_matrix()


def angles_from_rotation(R: np.ndarray, euler: str = "xyz") -> np.ndarray:
    """Three angles in degrees of ``R`` under ``euler`` (inverse of :func:`rotation_from_angles`)."""
    check_euler(euler)
    rot = Rotation.from_matrix(np.asarray(R, dtype=float))
    if euler == "rotvec":
        return np.rad2deg(rot.as_rotvec())
    import warnings

    with warnings.catch_warnings():  # gimbal lock: SciPy warns and picks one solution, which is fine
        warnings.simplefilter("ignore", UserWarning)
        return rot.as_euler(euler, degrees=True)


def pose_to_matrix(pose: Sequence[float], euler: str = "xyz") -> np.ndarray:
    """4×4 homogeneous transform (mm) from ``(x, y, z, rx, ry, rz)``."""
    p = np.asarray(pose, dtype=float).reshape(-1)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise PinposeError("BAD_ARGUMENT", f"a pose needs six finite numbers x,y,z,rx,ry,rz; got {list(p)}")
    T = np.eye(4)
    T[:3, :3] = rotation_from_angles(p[3:], euler)
    T[:3, 3] = p[:3]
    return T


def matrix_to_pose(T: np.ndarray, euler: str = "xyz") -> np.ndarray:
    """``(x, y, z, rx, ry, rz)`` (mm, deg) of a 4×4 transform."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[:3, 3], angles_from_rotation(T[:3, :3], euler)])


def parse_pose(text: str) -> np.ndarray:
    """Parse ``"X,Y,Z,RX,RY,RZ"`` (mm, deg) into six floats; ``BAD_ARGUMENT`` when malformed."""
    parts = [t.strip() for t in str(text).replace(";", ",").split(",")]
    try:
        vals = [float(t) for t in parts]
    except ValueError:
        vals = []
    if len(vals) != 6 or not all(math.isfinite(v) for v in vals):
        raise PinposeError(
            "BAD_ARGUMENT", f"a robot pose is six numbers X,Y,Z,RX,RY,RZ (mm, deg), e.g. 400,0,600,180,0,90; got {text!r}"
        )
    return np.array(vals)


def read_pose_csv(path: str | Path) -> np.ndarray:
    """Read a pose CSV (header ``x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg``, one row per station) → (N, 6).

    Blank lines and lines starting with ``#`` are skipped; extra columns (e.g. ``station``) are
    allowed and ignored.
    """
    p = Path(path)
    if not p.is_file():
        raise PinposeError("FILE_NOT_FOUND", f"pose file not found: {p}")
    with p.open(newline="", encoding="utf-8-sig") as fh:
        rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise PinposeError("BAD_CALIBRATION", f"{p}: empty pose file; expected the header {','.join(POSE_HEADER)}")
    header = [h.strip().lower() for h in rows[0]]
    missing = [h for h in POSE_HEADER if h not in header]
    if missing:
        raise PinposeError(
            "BAD_CALIBRATION",
            f"{p}: header must contain {','.join(POSE_HEADER)} (missing {','.join(missing)}); got {','.join(rows[0])}",
        )
    cols = [header.index(h) for h in POSE_HEADER]
    out = []
    for lineno, row in enumerate(rows[1:], start=2):
        try:
            vals = [float(row[c]) for c in cols]
        except (ValueError, IndexError):
            raise PinposeError("BAD_CALIBRATION", f"{p}: row {lineno} is not six numbers: {','.join(row)}") from None
        if not all(math.isfinite(v) for v in vals):
            raise PinposeError("BAD_CALIBRATION", f"{p}: row {lineno} has a non-finite value: {','.join(row)}")
        out.append(vals)
    return np.array(out, dtype=float).reshape(-1, 6)


def write_pose_csv(path: str | Path, poses: Iterable[Sequence[float]]) -> None:
    """Write (N, 6) poses with the standard header (used by tests and examples)."""
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(POSE_HEADER)
        for p in poses:
            w.writerow([f"{float(v):.6f}" for v in p])


# --------------------------------------------------------------------------- checks


def _inv(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    R = T[:3, :3]
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


def motion_axes(transforms: Sequence[np.ndarray], min_angle_deg: float = MIN_MOTION_DEG) -> np.ndarray:
    """Unit rotation axes of the relative motions between all pairs of stations that rotate by
    at least ``min_angle_deg`` → (M, 3)."""
    axes = []
    for i in range(len(transforms)):
        for j in range(i + 1, len(transforms)):
            rel = transforms[i][:3, :3].T @ transforms[j][:3, :3]
            rv = Rotation.from_matrix(rel).as_rotvec()
            ang = np.linalg.norm(rv)
            if np.rad2deg(ang) >= min_angle_deg:
                axes.append(rv / ang)
    return np.array(axes).reshape(-1, 3)


def check_motions(robot_T: Sequence[np.ndarray], target_T: Sequence[np.ndarray] | None = None) -> None:
    """Refuse what hand-eye calibration cannot solve: fewer than 3 stations, or motions whose
    rotation axes are all parallel (then the transform along that axis is unobservable)."""
    n = len(robot_T)
    if target_T is not None and len(target_T) != n:
        raise PinposeError(
            "BAD_CALIBRATION", f"robot and target pose files must have one row per station each; got {n} and {len(target_T)}"
        )
    if n < 3:
        raise PinposeError(
            "BAD_CALIBRATION",
            f"hand-eye calibration needs at least 3 stations (two motions with non-parallel rotation axes); got {n}",
        )
    axes = motion_axes(robot_T)
    if len(axes) < 2:
        raise PinposeError(
            "BAD_CALIBRATION",
            f"degenerate motions: fewer than two robot motions rotate by at least {MIN_MOTION_DEG}°; "
            "tilt the flange about at least two different axes between stations",
        )
    # largest angle between any two axes, sign-free
    c = np.abs(axes @ axes.T)
    best = float(np.rad2deg(np.arccos(np.clip(c.min(), 0.0, 1.0))))
    if best < MIN_AXIS_ANGLE_DEG:
        raise PinposeError(
            "BAD_CALIBRATION",
            f"degenerate motions: all robot rotations are about parallel axes (largest angle between axes {best:.2f}° "
            f"< {MIN_AXIS_ANGLE_DEG}°); tilt the flange about at least two different axes between stations",
        )


# --------------------------------------------------------------------------- solve


@dataclass
class HandEyeResult:
    """Result of :func:`calibrate_hand_eye`.

    Attributes
    ----------
    matrix : (4, 4) ndarray
        eye-in-hand: ``T_gripper_cam`` (camera → flange); eye-to-hand: ``T_base_cam``.
    setup, method, euler : str
    other : (4, 4) ndarray
        The constant transform the stations share: eye-in-hand ``T_base_target`` (target in the
        base frame), eye-to-hand ``T_gripper_target`` (target on the flange).
    residuals : list of dict
        Per station: ``translation_mm`` and ``rotation_deg`` of that station's estimate of
        ``other`` from the consensus.
    """

    matrix: np.ndarray
    setup: str
    method: str
    euler: str
    other: np.ndarray
    residuals: list = field(default_factory=list)
    refined: bool = False

    @property
    def rms_translation_mm(self) -> float:
        return float(np.sqrt(np.mean([r["translation_mm"] ** 2 for r in self.residuals])))

    @property
    def rms_rotation_deg(self) -> float:
        return float(np.sqrt(np.mean([r["rotation_deg"] ** 2 for r in self.residuals])))

    def to_dict(self) -> dict:
        name = "gripper_from_camera" if self.setup == "eye-in-hand" else "base_from_camera"
        return {
            "matrix": np.round(self.matrix, 9).tolist(),
            "transform": name,
            "setup": self.setup,
            "method": self.method,
            "refined": self.refined,
            "euler": self.euler,
            "units": "mm",
            "pose": dict(zip(("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"),
                             np.round(matrix_to_pose(self.matrix, self.euler), 6).tolist())),
            "residuals": self.residuals,
            "rms_translation_mm": round(self.rms_translation_mm, 6),
            "rms_rotation_deg": round(self.rms_rotation_deg, 6),
            "stations": len(self.residuals),
        }


def _split(Ts: Sequence[np.ndarray]):
    return [np.ascontiguousarray(T[:3, :3]) for T in Ts], [np.ascontiguousarray(T[:3, 3].reshape(3, 1)) for T in Ts]


def _rt(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def _average(Ts: Sequence[np.ndarray]) -> np.ndarray:
    rot = Rotation.from_matrix(np.array([T[:3, :3] for T in Ts])).mean()
    return _rt(rot.as_matrix(), np.mean([T[:3, 3] for T in Ts], axis=0))


def _deviation(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    dt = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    dr = float(np.rad2deg(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()))
    return dt, dr


def calibrate_hand_eye(
    robot_poses: np.ndarray,
    target_poses: np.ndarray,
    setup: str = "eye-in-hand",
    method: str = "tsai",
    euler: str = "xyz",
    target_euler: str | None = None,
    refine: bool = True,
) -> HandEyeResult:
    """Solve hand-eye calibration with OpenCV.

    Parameters
    ----------
    robot_poses : (N, 6) array
        Flange in the base frame per station, ``x,y,z`` mm and three angles in degrees.
    target_poses : (N, 6) array
        Calibration target in the camera frame per station, same format.
    setup : {"eye-in-hand", "eye-to-hand"}
    method : {"tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li"}
        The first five use ``cv2.calibrateHandEye``; ``shah`` and ``li`` use
        ``cv2.calibrateRobotWorldHandEye``.
    euler : str
        SciPy Euler sequence (or ``"rotvec"``) of the robot poses.
    target_euler : str, optional
        Of the target poses; defaults to ``euler``.
    refine : bool
        Polish OpenCV's solution by nonlinear least squares over both unknown transforms
        (residual: distances in mm of points around the target, mapped through each station's
        chain). The linear methods (andreff, li) gain most from it.

    Returns
    -------
    HandEyeResult
    """
    import cv2

    if setup not in SETUPS:
        raise PinposeError("BAD_ARGUMENT", f"--setup must be one of {', '.join(SETUPS)}; got {setup!r}")
    method = str(method).lower()
    if method not in METHODS:
        raise PinposeError("BAD_ARGUMENT", f"--method must be one of {', '.join(METHODS)}; got {method!r}")
    check_euler(euler)
    target_euler = check_euler(target_euler or euler)
    robot_poses = np.asarray(robot_poses, dtype=float).reshape(-1, 6)
    target_poses = np.asarray(target_poses, dtype=float).reshape(-1, 6)
    T_bg = [pose_to_matrix(p, euler) for p in robot_poses]  # flange in base
    T_ct = [pose_to_matrix(p, target_euler) for p in target_poses]  # target in camera
    check_motions(T_bg, T_ct)

    # eye-to-hand is eye-in-hand with the base and flange swapped: feed base-in-flange.
    T_in = T_bg if setup == "eye-in-hand" else [_inv(T) for T in T_bg]
    if method in HAND_EYE_METHODS:
        flag = getattr(cv2, f"CALIB_HAND_EYE_{method.upper()}")
        R_a, t_a = _split(T_in)
        R_b, t_b = _split(T_ct)
        try:
            R_x, t_x = cv2.calibrateHandEye(R_a, t_a, R_b, t_b, method=flag)
        except cv2.error as exc:
            raise PinposeError("BAD_CALIBRATION", f"OpenCV calibrateHandEye ({method}) failed: {exc}") from None
        X = _rt(R_x, t_x)  # camera -> flange (eye-in-hand) or camera -> base (eye-to-hand)
    else:
        flag = getattr(cv2, f"CALIB_ROBOT_WORLD_HAND_EYE_{method.upper()}")
        # OpenCV wants world->cam (target in camera) and base->gripper (base in flange frame).
        R_w, t_w = _split(T_ct)
        R_g, t_g = _split([_inv(T) for T in T_in])
        try:
            R_bw, t_bw, R_gc, t_gc = cv2.calibrateRobotWorldHandEye(R_w, t_w, R_g, t_g, method=flag)
        except cv2.error as exc:
            raise PinposeError("BAD_CALIBRATION", f"OpenCV calibrateRobotWorldHandEye ({method}) failed: {exc}") from None
        X = _inv(_rt(R_gc, t_gc))
    if not np.all(np.isfinite(X)):
        raise PinposeError("BAD_CALIBRATION", f"hand-eye calibration ({method}) gave no finite solution; check the poses")

    # Each station's estimate of the constant transform (target in base, or target in flange).
    per = [A @ X @ B for A, B in zip(T_in, T_ct)]
    other = _average(per)
    if refine:
        X, other = _refine(T_in, T_ct, X, other)
        per = [A @ X @ B for A, B in zip(T_in, T_ct)]
    residuals = []
    for i, P in enumerate(per):
        dt, dr = _deviation(other, P)
        residuals.append({"station": i, "translation_mm": round(dt, 6), "rotation_deg": round(dr, 6)})
    return HandEyeResult(matrix=X, setup=setup, method=method, euler=euler, other=other, residuals=residuals,
                         refined=bool(refine))


def _refine(T_in, T_ct, X0, Y0, half_size_mm: float = 100.0):
    """Least-squares polish of ``A_i X B_i = Y`` over ``X`` and ``Y`` (both 4×4)."""
    from scipy.optimize import least_squares

    # points around the target origin, in the target frame: the residual is in mm
    pts = half_size_mm * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, -1, 0]], dtype=float)
    pts_h = np.c_[pts, np.ones(len(pts))].T
    A = np.array(T_in)
    B = np.array(T_ct)

    def unpack(v):
        X = _rt(Rotation.from_rotvec(v[:3]).as_matrix() @ X0[:3, :3], X0[:3, 3] + v[3:6])
        Y = _rt(Rotation.from_rotvec(v[6:9]).as_matrix() @ Y0[:3, :3], Y0[:3, 3] + v[9:12])
        return X, Y

    def fun(v):
        X, Y = unpack(v)
        chain = A @ X @ B  # (N, 4, 4)
        got = chain @ pts_h  # (N, 4, P)
        want = Y @ pts_h
        return (got[:, :3, :] - want[None, :3, :]).ravel()

    sol = least_squares(fun, np.zeros(12), method="lm", x_scale=np.r_[[1e-3] * 3, [1.0] * 3, [1e-3] * 3, [1.0] * 3])
    if not sol.success or not np.all(np.isfinite(sol.x)):
        return X0, Y0
    return unpack(sol.x)


# --------------------------------------------------------------------------- files and use


def save_hand_eye(result: HandEyeResult, path: str | Path) -> None:
    """Write the calibration JSON (``{"matrix": ...}`` plus provenance and residuals)."""
    Path(path).write_text(json.dumps(result.to_dict(), indent=2) + "\n")


def load_hand_eye(path: str | Path) -> dict:
    """Read a calibration JSON; returns ``{"matrix": (4,4) ndarray, "setup": str or None, "euler": str or None}``.

    Accepts ``{"matrix": 4x4}`` (what :func:`save_hand_eye` writes), a bare 4×4 list, or
    ``{"T_base_cam": 4x4}`` (a synthetic scene's truth.json).
    """
    from .io import read_json

    p = Path(path)
    data = read_json(p, "BAD_CALIBRATION", "calibration file")
    setup = euler = None
    if isinstance(data, dict):
        setup, euler = data.get("setup"), data.get("euler")
        m = data.get("matrix", data.get("T_base_cam"))
    else:
        m = data
    T = check_matrix(m, str(p))
    return {"matrix": T, "setup": setup, "euler": euler}


def check_matrix(m, where: str = "matrix") -> np.ndarray:
    """A rigid 4×4 transform or ``BAD_CALIBRATION`` (the one check, :func:`pinpose.pose.check_transform`)."""
    from .pose import check_transform

    return check_transform(m, where)


def base_from_camera_with_robot_pose(hand_eye_matrix, robot_pose, euler: str = "xyz") -> np.ndarray:
    """Camera → base transform of one eye-in-hand shot: ``T_base_gripper(robot_pose) @ T_gripper_cam``.

    Parameters
    ----------
    hand_eye_matrix : (4, 4) array_like
        ``T_gripper_cam`` from ``calibrate-handeye --setup eye-in-hand``.
    robot_pose : str or sequence of 6 floats
        The flange pose when the cloud was taken, ``"X,Y,Z,RX,RY,RZ"`` (mm, deg).
    euler : str
        SciPy Euler sequence (or ``"rotvec"``) of ``robot_pose``.
    """
    X = check_matrix(hand_eye_matrix, "hand-eye matrix")
    pose = parse_pose(robot_pose) if isinstance(robot_pose, str) else np.asarray(robot_pose, dtype=float)
    return pose_to_matrix(pose, euler) @ X


def resolve_base_from_camera(calibration: dict | None, robot_pose=None, euler: str | None = None):
    """The camera → base matrix for one shot, or ``None`` when there is no calibration.

    ``calibration`` is what :func:`load_hand_eye` returns. With a ``robot_pose`` the matrix is the
    eye-in-hand ``T_gripper_cam`` and the result is ``T_base_gripper(pose) @ T_gripper_cam``;
    without one it is used as ``T_base_cam`` as it stands (eye-to-hand, or a fixed camera).
    ``euler`` defaults to the calibration file's convention, then ``"xyz"``.

    Raises ``BAD_ARGUMENT`` for a robot pose without calibration or with an eye-to-hand one, and
    for an eye-in-hand calibration used without a robot pose.
    """
    if calibration is None:
        if robot_pose is not None:
            raise PinposeError("BAD_ARGUMENT", "a robot pose needs a hand-eye calibration (--base-from-camera hand_eye.json)")
        return None
    setup = calibration.get("setup")
    euler = euler or calibration.get("euler") or "xyz"
    if robot_pose is None:
        if setup == "eye-in-hand":
            raise PinposeError(
                "BAD_ARGUMENT",
                "the calibration is eye-in-hand (camera on the flange): give the robot pose of the shot "
                "(--robot-pose X,Y,Z,RX,RY,RZ)",
            )
        return calibration["matrix"]
    if setup == "eye-to-hand":
        raise PinposeError(
            "BAD_ARGUMENT", "the calibration is eye-to-hand (fixed camera): its matrix is camera -> base already; drop the robot pose"
        )
    return base_from_camera_with_robot_pose(calibration["matrix"], robot_pose, euler)
