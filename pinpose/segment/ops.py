"""PointNet++ sampling, grouping and interpolation ops.

Two backends give the same answers:

``open3d``
    The native CPU kernels in :mod:`open3d.ml.torch.ops` (built against torch 2.13.0 CPU).
    They have sharp edges, all handled here: they accept float32 / int32 only, they give
    silently wrong answers on non-contiguous tensors, they carry no autograd (so
    :func:`three_interpolate` wraps them in an :class:`torch.autograd.Function` whose backward is
    ``three_interpolate_grad``), ``three_nn`` returns *squared* distances, and ``ball_query``
    pads a short neighbourhood with its first hit (and returns all zeros when there is no hit).
``torch``
    Pure PyTorch with the same semantics, for other torch builds (CUDA on the GPU machine, or
    when Open3D's ML ops are missing). Slower on CPU, chunked to bound memory.

The backend is chosen per call: ``"auto"`` (default) uses Open3D for CPU tensors when its ops
import, else PyTorch. ``PINPOSE_OPS=torch|open3d|auto`` overrides the default process-wide, and
:func:`set_backend` changes it at run time.

Shapes follow the reference implementation: coordinates ``(B, N, 3)``, features
``(B, C, N)``; indices are returned as ``int64`` so they can be used with :func:`torch.gather`.
"""

from __future__ import annotations

import os

import torch

__all__ = [
    "available_backends",
    "ball_query",
    "furthest_point_sampling",
    "get_backend",
    "set_backend",
    "three_interpolate",
    "three_nn",
]

_o3d_ops = None
_o3d_tried = False
_BACKEND = os.environ.get("PINPOSE_OPS", "auto").strip().lower() or "auto"


def _open3d_ops():
    """The ``open3d.ml.torch.ops`` module, or ``None`` when it does not import."""
    global _o3d_ops, _o3d_tried
    if not _o3d_tried:
        _o3d_tried = True
        try:
            import open3d.ml.torch.ops as ops  # noqa: PLC0415  (heavy, imported lazily)

            _o3d_ops = ops
        except Exception:  # pragma: no cover - depends on the installed wheels
            _o3d_ops = None
    return _o3d_ops


def available_backends() -> list[str]:
    """Backends that work in this process (``"torch"`` always does)."""
    return (["open3d"] if _open3d_ops() is not None else []) + ["torch"]


def set_backend(name: str) -> None:
    """Set the process-wide default backend: ``"auto"``, ``"open3d"`` or ``"torch"``."""
    global _BACKEND
    if name not in ("auto", "open3d", "torch"):
        raise ValueError(f"unknown ops backend {name!r}; use auto, open3d or torch")
    _BACKEND = name


def get_backend() -> str:
    """The process-wide default backend name (may be ``"auto"``)."""
    return _BACKEND


def _resolve(backend: str | None, *tensors: torch.Tensor) -> str:
    name = backend or _BACKEND
    if name == "auto":
        on_cpu = all(t.device.type == "cpu" for t in tensors)
        return "open3d" if on_cpu and _open3d_ops() is not None else "torch"
    if name == "open3d" and _open3d_ops() is None:
        raise RuntimeError("open3d.ml.torch.ops is not available; use the torch backend")
    if name not in ("open3d", "torch"):
        raise ValueError(f"unknown ops backend {name!r}")
    return name


def _f32(t: torch.Tensor) -> torch.Tensor:
    """float32 and contiguous (the Open3D kernels read raw memory and assume both)."""
    return t.detach().to(torch.float32).contiguous()


def _i32(t: torch.Tensor) -> torch.Tensor:
    return t.detach().to(torch.int32).contiguous()


# --------------------------------------------------------------------------- sampling
def furthest_point_sampling(
    xyz: torch.Tensor, npoint: int, backend: str | None = None
) -> torch.Tensor:
    """Indices of ``npoint`` points picked by furthest point sampling, starting at index 0.

    Parameters
    ----------
    xyz : (B, N, 3) float tensor
    npoint : int
        Number of samples (``npoint <= N``).

    Returns
    -------
    (B, npoint) int64 tensor. Ties go to the lowest index (as in the Open3D kernel).
    """
    if xyz.dim() != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"xyz must be (B, N, 3), got {tuple(xyz.shape)}")
    n = xyz.shape[1]
    if not 0 < npoint <= n:
        raise ValueError(f"npoint must be in 1..{n}, got {npoint}")
    if _resolve(backend, xyz) == "open3d":
        return _open3d_ops().furthest_point_sampling(_f32(xyz), int(npoint)).long()
    return _fps_torch(_f32(xyz), int(npoint))


def _fps_torch(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    b, n, _ = xyz.shape
    out = torch.zeros(b, npoint, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), 1e10, dtype=torch.float32, device=xyz.device)
    last = torch.zeros(b, dtype=torch.long, device=xyz.device)
    rows = torch.arange(b, device=xyz.device)
    for i in range(1, npoint):
        d = ((xyz - xyz[rows, last][:, None, :]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        last = torch.argmax(dist, dim=1)  # first maximum on ties
        out[:, i] = last
    return out


# --------------------------------------------------------------------------- grouping
def ball_query(
    xyz: torch.Tensor,
    centers: torch.Tensor,
    radius: float,
    nsample: int,
    backend: str | None = None,
) -> torch.Tensor:
    """Up to ``nsample`` neighbours of each centre within ``radius`` (strictly less than).

    Neighbours come in index order (not distance order); a neighbourhood with fewer hits is
    padded with its first hit; a centre with no hit at all gets index 0 throughout (the
    reference CUDA semantics, which the Open3D kernel follows).

    Parameters
    ----------
    xyz : (B, N, 3) float tensor
    centers : (B, M, 3) float tensor
    radius : float, same units as the coordinates
    nsample : int

    Returns
    -------
    (B, M, nsample) int64 tensor of indices into ``xyz``.
    """
    if xyz.dim() != 3 or centers.dim() != 3 or xyz.shape[0] != centers.shape[0]:
        raise ValueError("xyz must be (B, N, 3) and centers (B, M, 3)")
    if _resolve(backend, xyz, centers) == "open3d":
        out = _open3d_ops().ball_query(_f32(xyz), _f32(centers), float(radius), int(nsample))
        return out.long()
    return _ball_query_torch(_f32(xyz), _f32(centers), float(radius), int(nsample))


def _ball_query_torch(
    xyz: torch.Tensor, centers: torch.Tensor, radius: float, nsample: int, chunk: int = 256
) -> torch.Tensor:
    b, n, _ = xyz.shape
    m = centers.shape[1]
    r2 = radius * radius
    ar = torch.arange(n, device=xyz.device)
    outs = []
    for s in range(0, m, chunk):
        c = centers[:, s : s + chunk]
        # Same arithmetic as the kernel: sum of squared coordinate differences.
        d2 = ((c[:, :, None, :] - xyz[:, None, :, :]) ** 2).sum(-1)  # (B, m', N)
        cand = torch.where(d2 < r2, ar, n)  # hits keep their index, misses become n
        k = min(nsample, n)
        first = torch.topk(cand, k, dim=-1, largest=False, sorted=True).values
        if k < nsample:
            first = torch.cat([first, first.new_full((*first.shape[:2], nsample - k), n)], -1)
        pad = first[..., :1]
        pad = torch.where(pad == n, torch.zeros_like(pad), pad)  # no hit at all -> 0
        outs.append(torch.where(first == n, pad, first))
    return torch.cat(outs, dim=1) if outs else torch.zeros(b, 0, nsample, dtype=torch.long)


# --------------------------------------------------------------------------- interpolation
def three_nn(
    query: torch.Tensor, known: torch.Tensor, backend: str | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The three nearest ``known`` points of each ``query`` point.

    Parameters
    ----------
    query : (B, n, 3) float tensor
    known : (B, m, 3) float tensor, ``m >= 3``

    Returns
    -------
    dist2 : (B, n, 3) float32, **squared** distances, ascending
    idx : (B, n, 3) int64
    """
    if known.shape[1] < 3:
        raise ValueError("three_nn needs at least 3 known points")
    if _resolve(backend, query, known) == "open3d":
        d2, idx = _open3d_ops().three_nn(_f32(query), _f32(known))
        return d2, idx.long()
    return _three_nn_torch(_f32(query), _f32(known))


def _three_nn_torch(query: torch.Tensor, known: torch.Tensor, chunk: int = 2048):
    d_out, i_out = [], []
    for s in range(0, query.shape[1], chunk):
        q = query[:, s : s + chunk]
        d2 = ((q[:, :, None, :] - known[:, None, :, :]) ** 2).sum(-1)
        d, i = torch.topk(d2, 3, dim=-1, largest=False, sorted=True)
        d_out.append(d)
        i_out.append(i)
    return torch.cat(d_out, 1), torch.cat(i_out, 1)


class _ThreeInterpolateO3D(torch.autograd.Function):
    """Open3D's ``three_interpolate`` with ``three_interpolate_grad`` as its backward."""

    @staticmethod
    def forward(ctx, features, idx, weight):
        ops = _open3d_ops()
        idx32, w = _i32(idx), _f32(weight)
        ctx.save_for_backward(idx32, w)
        ctx.m = features.shape[2]
        ctx.dtype = features.dtype
        return ops.three_interpolate(_f32(features), idx32, w).to(features.dtype)

    @staticmethod
    def backward(ctx, grad_out):
        idx32, w = ctx.saved_tensors
        g = _open3d_ops().three_interpolate_grad(_f32(grad_out), idx32, w, int(ctx.m))
        return g.to(ctx.dtype), None, None


def three_interpolate(
    features: torch.Tensor,
    idx: torch.Tensor,
    weight: torch.Tensor,
    backend: str | None = None,
) -> torch.Tensor:
    """Weighted sum of three known features per query point (differentiable in ``features``).

    Parameters
    ----------
    features : (B, C, m) float tensor
    idx : (B, n, 3) integer tensor into the ``m`` known points
    weight : (B, n, 3) float tensor (treated as a constant: no gradient flows into it)

    Returns
    -------
    (B, C, n) tensor, ``out[b, c, i] = sum_k weight[b, i, k] * features[b, c, idx[b, i, k]]``.
    """
    if _resolve(backend, features, idx, weight) == "open3d":
        return _ThreeInterpolateO3D.apply(features, idx, weight)
    b, c, _ = features.shape
    n = idx.shape[1]
    flat = idx.long().reshape(b, 1, n * 3).expand(b, c, n * 3)
    gathered = torch.gather(features, 2, flat).reshape(b, c, n, 3)
    return (gathered * weight.detach().to(features.dtype)[:, None, :, :]).sum(-1)
