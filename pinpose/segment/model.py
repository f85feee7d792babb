"""PointNet++ semantic segmentation (Qi et al. 2017) for background / lug plate / pin.

Set-abstraction (SA) levels sample centres by furthest point sampling, group neighbours by
ball query, run a shared MLP on each group (relative coordinates divided by the ball radius,
plus the previous level's features) and max-pool. Feature-propagation (FP) levels carry
features back to the denser level by inverse-distance interpolation over the three nearest
coarser points, concatenate the skip features and run a shared MLP. A 1×1 head gives the
per-point class logits.

Grouping, as in §2.1 of the paper and the PointNet++ paper:

``ssg`` (default)
    single-scale grouping: one radius per SA level.
``msg``
    multi-scale grouping: several concentric radii per SA level, features concatenated.
``mrg``
    multi-resolution grouping: each SA level concatenates (a) the summary of the previous
    level's features in the ball (as in SSG) with (b) a PointNet applied directly to the raw
    input points in the same ball, so a level sees both the coarse and the finest resolution.

Input: coordinates only, ``(B, N, 3)`` float32 in the *normalised* frame documented in
:mod:`pinpose.segment.data` (radii below are in those units: 0.25 = 25 mm). The coordinates
are also each point's level-0 feature (``xyz_features``), so the last FP level can place a
label boundary between SA centres. Optional extra per-point features (normals:
``pinpose train --normals``) go in ``features`` ``(B, C, N)`` with ``in_channels = C``, or ride
along as ``(B, N, 3 + C)`` input.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from . import ops

NUM_CLASSES = 3
CLASS_NAMES = ("background", "plate", "pin")


@dataclass
class ModelConfig:
    """Layer sizes of the network (saved with the weights, so a checkpoint rebuilds itself)."""

    variant: str = "ssg"  # ssg | msg | mrg
    num_classes: int = NUM_CLASSES
    in_channels: int = 0
    npoints: tuple[int, ...] = (512, 128, 32, 8)
    #: If set, each SA level samples ``max(4, round(N * ratio))`` centres of an N-point input
    #: instead of ``npoints``: the centres' density per unit area then does not depend on N, so
    #: a network trained on small views runs unchanged on larger ones (npoints are then the
    #: counts at N = 16384, for the record).
    npoint_ratios: tuple[float, ...] | None = (1 / 32, 1 / 128, 1 / 512, 1 / 2048)
    #: One tuple of radii per SA level (one radius for ssg/mrg, several for msg).
    radii: tuple[tuple[float, ...], ...] = ((0.25,), (0.5,), (1.0,), (2.0,))
    nsamples: tuple[tuple[int, ...], ...] = ((16,), (32,), (32,), (32,))
    #: One MLP (tuple of widths) per SA level; msg uses the same MLP widths for every radius.
    sa_mlps: tuple[tuple[int, ...], ...] = ((16, 16, 32), (32, 32, 64), (64, 64, 128), (128, 128, 256))
    #: One MLP per FP level, from the coarsest back to the input points.
    fp_mlps: tuple[tuple[int, ...], ...] = ((128, 128), (128, 64), (64, 64), (64, 64))
    #: Raw-point PointNet widths for the mrg branch.
    mrg_mlp: tuple[int, ...] = (16, 32)
    head: int = 64
    dropout: float = 0.0
    #: Use each point's (normalised) xyz as its level-0 feature, so the last FP level sees where
    #: a point is and not only what its SA neighbours say (fine label boundaries).
    xyz_features: bool = True
    #: Normalisation used by the data pipeline (see pinpose.segment.data); stored for the record.
    scale_mm: float = 100.0
    extra: dict = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "ModelConfig":
        d = json.loads(text)
        d.setdefault("xyz_features", False)  # files written before the option existed
        d.setdefault("npoint_ratios", None)  # files written before the option existed
        for k in ("npoints", "mrg_mlp", "npoint_ratios"):
            if k in d and d[k] is not None:
                d[k] = tuple(d[k])
        for k in ("radii", "nsamples", "sa_mlps", "fp_mlps"):
            if k in d:
                d[k] = tuple(tuple(x) for x in d[k])
        return cls(**d)

    def validate(self) -> None:
        if self.variant not in ("ssg", "msg", "mrg"):
            raise ValueError(f"unknown variant {self.variant!r}: ssg, msg or mrg")
        n = len(self.npoints)
        if not (len(self.radii) == len(self.nsamples) == len(self.sa_mlps) == n == len(self.fp_mlps)):
            raise ValueError("npoints, radii, nsamples, sa_mlps and fp_mlps need one entry per level")
        for r, k in zip(self.radii, self.nsamples):
            if len(r) != len(k) or (self.variant != "msg" and len(r) != 1):
                raise ValueError("ssg/mrg need one radius per level; msg needs len(radii)==len(nsamples)")


def _mlp2d(widths: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(widths[:-1], widths[1:]):
        layers += [nn.Conv2d(a, b, 1, bias=False), nn.BatchNorm2d(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def _mlp1d(widths: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(widths[:-1], widths[1:]):
        layers += [nn.Conv1d(a, b, 1, bias=False), nn.BatchNorm1d(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def gather_points(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``points`` (B, N, C) indexed by ``idx`` (B, ...) -> (B, ..., C)."""
    b = points.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(points, 1, flat[..., None].expand(-1, -1, points.shape[-1]))
    return out.reshape(*idx.shape, points.shape[-1])


def _first_for_all(op, shared: bool, *tensors_then_args):
    """``op`` on the batch, or (``shared``) on its first element only, expanded to the batch."""
    if not shared:
        return op(*tensors_then_args)
    b = tensors_then_args[0].shape[0]
    args = [a[:1] if isinstance(a, torch.Tensor) else a for a in tensors_then_args]
    out = op(*args)
    if isinstance(out, tuple):
        return tuple(o.expand(b, *o.shape[1:]) for o in out)
    return out.expand(b, *out.shape[1:])


def group(
    xyz: torch.Tensor,
    feats: torch.Tensor | None,
    centers: torch.Tensor,
    radius: float,
    nsample: int,
    shared: bool = False,
) -> torch.Tensor:
    """Ball-query groups as (B, 3 + C, M, K): relative xyz / radius, then features.

    ``shared``: the batch holds one point set under different translations, so the neighbour
    indices of the first are every view's (the query runs once).
    """
    idx = _first_for_all(ops.ball_query, shared, xyz, centers, radius, nsample)  # (B, M, K)
    rel = (gather_points(xyz, idx) - centers[:, :, None, :]) / radius  # (B, M, K, 3)
    parts = [rel.permute(0, 3, 1, 2)]
    if feats is not None:
        f = gather_points(feats.transpose(1, 2).contiguous(), idx)  # (B, M, K, C)
        parts.append(f.permute(0, 3, 1, 2))
    return torch.cat(parts, 1)


class SetAbstraction(nn.Module):
    """One SA level: FPS centres, ball-query groups per radius, shared MLP, max-pool."""

    def __init__(self, npoint, radii, nsamples, in_ch, mlp, mrg_mlp=None):
        super().__init__()
        self.npoint = npoint
        self.radii = tuple(float(r) for r in radii)
        self.nsamples = tuple(int(k) for k in nsamples)
        self.branches = nn.ModuleList(_mlp2d([3 + in_ch, *mlp]) for _ in self.radii)
        self.mrg = _mlp2d([3, *mrg_mlp]) if mrg_mlp else None
        self.out_ch = mlp[-1] * len(self.radii) + (mrg_mlp[-1] if mrg_mlp else 0)

    def forward(self, xyz, feats, raw_xyz=None, npoint=None, shared=False):
        idx = _first_for_all(ops.furthest_point_sampling, shared, xyz, min(npoint or self.npoint, xyz.shape[1]))
        centers = gather_points(xyz, idx)
        outs = [
            mlp(group(xyz, feats, centers, r, k, shared)).amax(dim=3)
            for mlp, r, k in zip(self.branches, self.radii, self.nsamples)
        ]
        if self.mrg is not None:
            # The same ball over the raw input points: the finest-resolution view of the region.
            outs.append(self.mrg(group(raw_xyz, None, centers, self.radii[0], self.nsamples[0], shared)).amax(dim=3))
        return centers, torch.cat(outs, 1)


class FeaturePropagation(nn.Module):
    """One FP level: inverse-distance interpolation from 3 nearest coarse points + skip + MLP."""

    def __init__(self, in_ch, mlp):
        super().__init__()
        self.mlp = _mlp1d([in_ch, *mlp])
        self.out_ch = mlp[-1]

    def forward(self, xyz_dense, xyz_sparse, feats_dense, feats_sparse, shared=False):
        d2, idx = _first_for_all(ops.three_nn, shared, xyz_dense, xyz_sparse)
        w = 1.0 / (torch.sqrt(d2.clamp_min(0)) + 1e-8)
        w = w / w.sum(-1, keepdim=True)
        up = ops.three_interpolate(feats_sparse, idx, w)
        x = up if feats_dense is None else torch.cat([up, feats_dense], 1)
        return self.mlp(x)


class PointNet2Seg(nn.Module):
    """PointNet++ segmentation network; ``forward(xyz, features=None) -> logits (B, K, N)``."""

    def __init__(self, config: ModelConfig | None = None):
        super().__init__()
        self.config = cfg = config or ModelConfig()
        cfg.validate()
        self.sa = nn.ModuleList()
        ch = cfg.in_channels + (3 if cfg.xyz_features else 0)
        chans = [ch]
        for i, npoint in enumerate(cfg.npoints):
            mrg = cfg.mrg_mlp if (cfg.variant == "mrg" and i > 0) else None
            sa = SetAbstraction(npoint, cfg.radii[i], cfg.nsamples[i], ch, cfg.sa_mlps[i], mrg)
            self.sa.append(sa)
            ch = sa.out_ch
            chans.append(ch)
        self.fp = nn.ModuleList()
        for j, mlp in enumerate(cfg.fp_mlps):
            skip = chans[len(cfg.npoints) - 1 - j]
            fp = FeaturePropagation(ch + skip, mlp)
            self.fp.append(fp)
            ch = fp.out_ch
        self.head = nn.Sequential(
            nn.Conv1d(ch, cfg.head, 1, bias=False),
            nn.BatchNorm1d(cfg.head),
            nn.ReLU(inplace=True),
            nn.Dropout(cfg.dropout) if cfg.dropout > 0 else nn.Identity(),
            nn.Conv1d(cfg.head, cfg.num_classes, 1),
        )

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None, shared_geometry: bool = False) -> torch.Tensor:
        """Logits (B, K, N). ``shared_geometry``: the batch is one point set (same points, same
        order) under different translations, so sampling, ball queries and nearest neighbours
        (all translation-invariant) are computed once, for the first view, and the views differ
        only through their level-0 xyz features: about half the cost of a pass per further view."""
        shared = bool(shared_geometry) and xyz.shape[0] > 1
        if features is None and xyz.shape[-1] > 3:  # (B, N, 3 + C): xyz then per-point features
            xyz, features = xyz[..., :3], xyz[..., 3:].transpose(1, 2).contiguous()
        xyz = xyz.contiguous()
        if self.config.xyz_features:
            t = xyz.transpose(1, 2)
            features = t.contiguous() if features is None else torch.cat([t, features], 1)
        xyzs, feats = [xyz], [features]
        n_in = xyz.shape[1]
        ratios = self.config.npoint_ratios
        for i, sa in enumerate(self.sa):
            npoint = max(4, int(round(n_in * ratios[i]))) if ratios else None
            x, f = sa(xyzs[-1], feats[-1], raw_xyz=xyz, npoint=npoint, shared=shared)
            xyzs.append(x)
            feats.append(f)
        f = feats[-1]
        n = len(self.sa)
        for j, fp in enumerate(self.fp):
            dense = n - 1 - j
            f = fp(xyzs[dense], xyzs[dense + 1], feats[dense], f, shared)
        return self.head(f)


def build_model(config: ModelConfig | dict | None = None, **overrides) -> PointNet2Seg:
    """A model from a config (or the defaults), with keyword overrides; ``variant`` picks grouping.

    For ``variant="msg"`` without explicit radii, each level gets the SSG radius, half and
    double of it (neighbours k/2, k, k), with halved MLP widths per branch.
    """
    if isinstance(config, dict):
        config = ModelConfig.from_json(json.dumps(config))
    cfg = config or ModelConfig()
    d = asdict(cfg)
    d.update(overrides)
    cfg = ModelConfig.from_json(json.dumps(d))
    if cfg.variant == "msg" and all(len(r) == 1 for r in cfg.radii):
        cfg.radii = tuple((r[0] * 0.5, r[0], r[0] * 2.0) for r in cfg.radii)
        cfg.nsamples = tuple((max(4, k[0] // 2), k[0], k[0]) for k in cfg.nsamples)
        cfg.sa_mlps = tuple(tuple(max(4, w // 2) for w in m) for m in cfg.sa_mlps)
    return PointNet2Seg(cfg)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


# --------------------------------------------------------------------------- weights on disk
def save_weights(path, model: PointNet2Seg, meta: dict | None = None) -> None:
    """Write the model's tensors as safetensors with its config (and ``meta``) in the header."""
    import os  # noqa: PLC0415

    from safetensors.torch import save_file  # noqa: PLC0415

    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    header = {"config": model.config.to_json(), "format": "pinpose-seg-1", "meta": json.dumps(meta or {}, sort_keys=True)}
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        save_file(state, tmp, metadata=header)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def load_weights(path) -> tuple[PointNet2Seg, dict]:
    """Rebuild a model from a ``.safetensors`` file, or from a training checkpoint (``.pt``,
    read with ``torch.load(weights_only=True)``). Returns ``(model in eval mode, meta)``."""
    from pathlib import Path  # noqa: PLC0415

    from ..errors import PinposeError  # noqa: PLC0415

    p = Path(path)
    if not p.exists():
        raise PinposeError("FILE_NOT_FOUND", f"{p}: no such weights file")
    try:
        if p.suffix == ".safetensors":
            from safetensors import safe_open  # noqa: PLC0415

            with safe_open(str(p), framework="pt") as fh:
                header = fh.metadata() or {}
                state = {k: fh.get_tensor(k) for k in fh.keys()}
            cfg = ModelConfig.from_json(header["config"])
            meta = json.loads(header.get("meta", "{}"))
        else:
            ck = torch.load(str(p), map_location="cpu", weights_only=True)
            state = ck["model"]
            cfg = ModelConfig.from_json(ck["config"])
            meta = json.loads(ck.get("meta", "{}"))
    except PinposeError:
        raise
    except Exception as exc:
        raise PinposeError("BAD_FILE", f"{p}: not a pinpose segmentation weights file ({type(exc).__name__}: {exc})") from None
    try:
        model = PointNet2Seg(cfg)
        model.load_state_dict(state)
    except Exception as exc:
        raise PinposeError("BAD_FILE", f"{p}: weights do not fit their model config ({type(exc).__name__}: {str(exc)[:200]})") from None
    return model.eval(), meta
