"""Training loop: ``pinpose train`` and ``torchrun ... -m pinpose.segment.train``.

Defaults are the paper's Table 1: Adam, learning rate 0.001 with a step decay every 20
epochs (factor 0.7), batch 4, 250 epochs. One epoch is one view of every training scene
(coarse or fine, see :mod:`pinpose.segment.data`).

Files written next to ``--out W.safetensors`` (rank 0 only):

* ``W.safetensors`` the best model so far by validation mIoU (the shippable file);
* ``W.last.safetensors`` the model after the last epoch;
* ``W.ckpt.pt`` everything ``--resume`` needs (model, optimizer, scheduler, epoch, best
  score), plain tensors and numbers, readable with ``torch.load(weights_only=True)``;
* ``W.log.jsonl`` one line per epoch (loss, validation metrics, time).

Determinism: ``--seed`` fixes the initial weights, the order of scenes and every sampling
and augmentation draw (numpy generators keyed by seed, epoch and item); with the same
thread count and number of processes two runs give the same weights.

Data parallel: under ``torchrun --nproc_per_node K`` (env ``WORLD_SIZE``) the script joins a
gloo process group, wraps the model in ``DistributedDataParallel`` and gives each rank its
share of every epoch's scenes; validation confusion matrices are summed over ranks.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import PinposeError
from . import data as D
from .metrics import SegMeter
from .model import ModelConfig, build_model, count_parameters, load_weights, save_weights

#: Named model sizes. ``tiny`` is for tests; ``small`` is the shipped model.
PRESETS: dict[str, dict] = {
    "tiny": dict(
        npoints=(128, 32),
        npoint_ratios=None,
        radii=((0.3,), (0.8,)),
        nsamples=((8,), (8,)),
        sa_mlps=((8, 16), (16, 32)),
        fp_mlps=((32,), (16,)),
        mrg_mlp=(8,),
        head=16,
    ),
    "small": dict(),  # ModelConfig defaults
    "base": dict(
        sa_mlps=((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 256, 512)),
        fp_mlps=((256, 256), (256, 128), (128, 128), (128, 128, 128)),
        head=128,
    ),
}


@dataclass
class TrainConfig:
    data: str
    out: str
    val: str | None = None
    epochs: int = 250
    batch: int = 4
    lr: float = 1e-3
    lr_step: int = 20
    lr_gamma: float = 0.7
    weight_decay: float = 1e-4
    seed: int = 0
    points: int = D.N_POINTS
    preset: str = "small"
    variant: str = "ssg"
    threads: int = 1
    resume: bool = False
    #: Start from these weights (fine-tuning): fresh optimizer and schedule, epoch 0.
    init: str | None = None
    val_fraction: float = 0.1
    p_fine: float = 0.5
    #: Among fine views: crops centred on plate points away from the pin / on background.
    #: 0 by default: inference only crops around pins, and a 128 mm crop of plate with no pin
    #: in it looks like any other steel face (the label is not decidable from the crop).
    p_plate: float = 0.0
    p_background: float = 0.0
    #: Coarse views' origin moved at random by up to this much (mm): see ``Augment.coarse_shift_mm``.
    #: Off by default: 400 mm, continued from the shipped weights, cost the coarse pass 17 points of
    #: whole-scene mIoU after 23 epochs (docs/model-card.md).
    coarse_shift_mm: float = 0.0
    #: Share of training views given stray returns (``Augment.stray_prob``; 0: off) and the largest
    #: share of a coarse view's points they take (fine views: half of it).
    stray_prob: float = 0.0
    stray_share_max: float = 0.5
    #: Per-point normals as input features (in_channels 3); with --init, taken from the weights.
    normals: bool = False
    #: Mix in views from other datasets: {"synth": 0.5} = half of each epoch's views synthetic.
    mix: dict | None = None
    #: Synthetic scenes for ``mix["synth"]``; when not given, generated once beside ``out``.
    synth_data: str | None = None
    synth_seed: int = 1000
    synth_n: int = 0  # scenes to generate when synth_data is not given (0: as many as training scans, >= 20)
    max_steps: int = 0  # stop after this many optimizer steps (0: no limit); for smoke tests
    cache_dir: str | None = None
    progress: bool = True


def _dist():
    """(rank, world) and initialise gloo when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1:
        import torch.distributed as dist  # noqa: PLC0415

        if not dist.is_initialized():
            dist.init_process_group("gloo")
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def parse_mix(text: str | dict | None) -> dict[str, float]:
    """``synth=0.5`` (``NAME=FRACTION[,...]``) as ``{"synth": 0.5}``; only ``synth`` is known."""
    if not text:
        return {}
    if isinstance(text, dict):
        items = list(text.items())
    else:
        items = []
        for part in str(text).split(","):
            name, sep, val = part.partition("=")
            if not sep:
                raise PinposeError("BAD_ARGUMENT", f"--mix {text!r}: expected NAME=FRACTION, e.g. synth=0.5")
            items.append((name.strip(), val.strip()))
    out = {}
    for name, val in items:
        if name != "synth":
            raise PinposeError("BAD_ARGUMENT", f"--mix: unknown source {name!r} (known: synth)")
        try:
            f = float(val)
        except ValueError:
            raise PinposeError("BAD_ARGUMENT", f"--mix {name}={val}: not a number") from None
        if not 0.0 <= f < 1.0:
            raise PinposeError("BAD_ARGUMENT", f"--mix {name}={val}: the fraction must be in [0, 1)")
        out[name] = f
    return out


def synth_scenes(cfg: TrainConfig, n_train: int, log=print) -> list[Path]:
    """The synthetic scenes mixed into training: ``cfg.synth_data``, else generated once.

    Generated scenes go to ``<out stem>.synth/`` (dataset seed ``cfg.synth_seed``, the shipped
    model's training seed by default, every condition at random) and are reused by later runs
    that ask for the same seed and count.
    """
    if cfg.synth_data:
        return D.list_datasets(cfg.synth_data)
    n = cfg.synth_n or max(20, n_train)
    p = _paths(cfg.out)["best"]
    folder = p.with_name(p.stem + ".synth")
    man = folder / "manifest.json"
    try:
        ok = json.loads(man.read_text()).get("seed") == cfg.synth_seed and len(D.list_scenes(folder)) >= n
    except (OSError, ValueError, PinposeError):
        ok = False
    if not ok:
        from ..synth.dataset import write_dataset  # noqa: PLC0415

        log(f"generating {n} synthetic scenes (seed {cfg.synth_seed}) into {folder} for --mix")
        write_dataset(folder, n, seed=cfg.synth_seed, workers=1)
    return D.list_scenes(folder)[:n]


def _split(cfg: TrainConfig):
    """Training and validation scene folders (a deterministic hold-out when --val is not given).

    ``cfg.data`` may name several datasets (``DIR[,DIR...]``); the hold-out is drawn from all
    of them (the user's scans: validation says how the model does on *their* scenes).
    """
    train = D.list_datasets(cfg.data)
    if cfg.val:
        return train, D.list_datasets(cfg.val)
    k = max(1, int(round(len(train) * cfg.val_fraction))) if len(train) > 1 else 0
    order = np.random.default_rng(cfg.seed).permutation(len(train))
    val = sorted(train[i] for i in order[:k])
    tr = sorted(train[i] for i in order[k:])
    return tr, (val or tr[:1])


def class_weights(ds: D.SegDataset) -> torch.Tensor:
    """Cross-entropy weights ∝ 1/sqrt(frequency) over the cached training points, mean 1."""
    counts = np.zeros(3, np.float64)
    for f in ds.files:
        z = np.load(f, allow_pickle=False)
        counts += np.bincount(z["coarse_lab"], minlength=3)[:3]
        for j in range(int(z["n_pins"])):
            counts += np.bincount(z[f"crop{j}_lab"], minlength=3)[:3]
    w = 1.0 / np.sqrt(np.maximum(counts / max(counts.sum(), 1), 1e-4))
    return torch.tensor(w / w.mean(), dtype=torch.float32)


def _batches(n: int, batch: int, epoch: int, seed: int, rank: int, world: int) -> list[np.ndarray]:
    """This rank's batches of one epoch: one seeded permutation, dealt round-robin to ranks."""
    perm = np.random.default_rng([seed, 7919, epoch]).permutation(n)
    per = (n // world) // batch * batch if n >= world * batch else max(1, n // world)
    mine = perm[rank::world][:per] if world > 1 else perm
    return [mine[i : i + batch] for i in range(0, len(mine), batch) if len(mine[i : i + batch])]


def _collate(ds, idx):
    xs, ys = zip(*(ds[int(i)] for i in idx))
    return torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ys))


def evaluate_views(model, ds: D.SegDataset, batch: int = 4, rank: int = 0, world: int = 1) -> dict:
    """Network-level metrics on the deterministic validation views (sharded over ranks)."""
    model.eval()
    meter = SegMeter()
    idx = np.arange(len(ds))[rank::world]
    with torch.inference_mode():
        for s in range(0, len(idx), batch):
            x, y = _collate(ds, idx[s : s + batch])
            pred = model(x).argmax(1)
            for yi, pi in zip(y.numpy(), pred.numpy()):
                meter.add(yi, pi)
    model.train()
    total = torch.from_numpy(meter.total.copy())
    mious = torch.tensor([np.nansum(meter.scene_miou), float(len(meter.scene_miou))], dtype=torch.float64)
    if world > 1:
        import torch.distributed as dist  # noqa: PLC0415

        dist.all_reduce(total)
        dist.all_reduce(mious)
    from .metrics import binary, scores  # noqa: PLC0415

    out = scores(total.numpy())
    out["miou"] = float(mious[0] / max(mious[1], 1))
    out["binary_iou"] = scores(binary(total.numpy()))["iou"]
    return out


def _paths(out: str) -> dict[str, Path]:
    p = Path(out)
    stem = p.with_suffix("") if p.suffix == ".safetensors" else p
    return {
        "best": p if p.suffix == ".safetensors" else p.with_suffix(".safetensors"),
        "last": Path(f"{stem}.last.safetensors"),
        "ckpt": Path(f"{stem}.ckpt.pt"),
        "log": Path(f"{stem}.log.jsonl"),
        "report": Path(f"{stem}.report.json"),
    }


def train(cfg: TrainConfig, console=None) -> dict:
    """Run training; returns a summary dict (best metric, epochs run, paths)."""
    rank, world = _dist()
    torch.set_num_threads(max(1, cfg.threads))
    if cfg.preset not in PRESETS:
        raise PinposeError("BAD_ARGUMENT", f"unknown preset {cfg.preset!r}: {', '.join(PRESETS)}")
    if cfg.epochs < 1 or cfg.batch < 1 or not cfg.lr > 0 or cfg.points < 64:
        raise PinposeError("BAD_ARGUMENT", "epochs and batch must be >= 1, lr > 0, points >= 64")
    if not (0.0 <= cfg.p_background <= 1.0 and 0.0 <= cfg.p_plate <= 1.0 and 0.0 <= cfg.p_fine <= 1.0):
        raise PinposeError("BAD_ARGUMENT", "--p-background, --p-plate and --p-fine must lie in [0, 1]")
    if not (0.0 <= cfg.coarse_shift_mm <= 5000.0):
        raise PinposeError("BAD_ARGUMENT", f"--coarse-shift-mm {cfg.coarse_shift_mm} outside [0, 5000]")
    if not (0.0 <= cfg.stray_prob <= 1.0 and 0.0 <= cfg.stray_share_max < 1.0):
        raise PinposeError("BAD_ARGUMENT", f"--stray-returns {cfg.stray_prob} must lie in [0, 1] and --stray-share-max {cfg.stray_share_max} in [0, 1)")
    if not 0.0 < cfg.val_fraction < 1.0:
        raise PinposeError("BAD_ARGUMENT", f"--val-fraction {cfg.val_fraction}: must be between 0 and 1")
    if cfg.init and cfg.resume:
        raise PinposeError("BAD_ARGUMENT", "--init starts a new run from weights; --resume continues one: not both")
    paths = _paths(cfg.out)
    if rank == 0:
        paths["best"].parent.mkdir(parents=True, exist_ok=True)
        if not cfg.resume and paths["log"].exists():
            paths["log"].unlink()  # a new run starts a new log (--resume appends to it)
    cache = Path(cfg.cache_dir) if cfg.cache_dir else None  # None: each dataset's own .segcache
    mix = parse_mix(cfg.mix)
    tr_scenes, va_scenes = _split(cfg)

    def log(msg):
        if rank == 0:
            (console.print if console is not None else print)(msg, **({} if console is not None else {"file": sys.stderr}))

    log(f"train: {len(tr_scenes)} scenes, val: {len(va_scenes)} scenes, {world} process(es), {cfg.threads} thread(s)")
    start = None
    if cfg.init:
        start, _ = load_weights(cfg.init)
    normals = cfg.normals or (start is not None and start.config.in_channels == 3)
    t_cache = time.perf_counter()
    aug = D.Augment(coarse_shift_mm=cfg.coarse_shift_mm, stray_prob=cfg.stray_prob, stray_share_max=cfg.stray_share_max)
    train_ds = D.SegDataset(scenes=tr_scenes, cache_dir=cache, n_points=cfg.points, augment=aug, p_fine=cfg.p_fine,
                          p_plate=cfg.p_plate, p_background=cfg.p_background, seed=cfg.seed, normals=normals)
    if mix.get("synth", 0.0) > 0:
        syn = synth_scenes(cfg, len(tr_scenes), log) if rank == 0 else None
        if world > 1:  # rank 0 generates; the others wait for it, then read the same folder
            import torch.distributed as dist  # noqa: PLC0415

            dist.barrier()
            syn = syn or synth_scenes(cfg, len(tr_scenes), log)
        syn_ds = D.SegDataset(scenes=syn, cache_dir=cache, n_points=cfg.points, augment=aug, p_fine=cfg.p_fine,
                              p_plate=cfg.p_plate, p_background=cfg.p_background, seed=cfg.seed + 2, normals=normals)
        train_ds = D.MixedDataset(train_ds, syn_ds, mix["synth"], seed=cfg.seed)
        log(f"mix: {train_ds.n_extra} of {len(train_ds)} views per epoch from {len(syn)} synthetic scenes")
    val_ds = D.SegDataset(scenes=va_scenes, cache_dir=cache, n_points=cfg.points, augment=None, views_per_scene=2,
                          seed=cfg.seed + 1, normals=normals)
    log(f"caches ready in {time.perf_counter() - t_cache:.1f} s")

    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)
    mcfg = ModelConfig(variant=cfg.variant, in_channels=3 if normals else 0, **PRESETS[cfg.preset])
    model = build_model(mcfg)
    weights = class_weights(train_ds)
    start_epoch, best, step = 0, -1.0, 0
    init_val = None
    if cfg.init:
        mine = {k: tuple(v.shape) for k, v in model.state_dict().items()}
        theirs = {k: tuple(v.shape) for k, v in start.state_dict().items()}
        if mine != theirs or start.config.variant != model.config.variant:
            raise PinposeError("BAD_ARGUMENT", f"--init: {cfg.init} is a different model than --preset/--variant "
                                               f"({start.config.to_json()})")
        # same layers: keep the starting model whole, sampling settings included
        model = start
        init_val = evaluate_views(model, val_ds, cfg.batch, rank, world)
        log(f"starting weights {cfg.init}: val mIoU {init_val['miou']:.4f}")
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_step, gamma=cfg.lr_gamma)
    if cfg.resume:
        if not paths["ckpt"].exists():
            raise PinposeError("FILE_NOT_FOUND", f"--resume: no checkpoint at {paths['ckpt']}")
        ck = torch.load(paths["ckpt"], map_location="cpu", weights_only=True)
        if ck["config"] != model.config.to_json():
            raise PinposeError("BAD_ARGUMENT", "--resume: the checkpoint's model differs from --preset/--variant")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        start_epoch, best, step = int(ck["epoch"]) + 1, float(ck["best"]), int(ck["step"])
        log(f"resumed from {paths['ckpt']} at epoch {start_epoch}, best val mIoU {best:.4f}")
    net = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP  # noqa: PLC0415

        net = DDP(model)
    meta_base = {
        "train_config": {k: v for k, v in asdict(cfg).items() if k not in ("progress",)},
        "class_weights": weights.tolist(),
        "normalisation": f"(xyz_mm - centre) / {D.SCALE_MM} mm; fine crops {D.CROP_RADIUS_MM} mm at {D.FINE_VOXEL_MM} mm voxels",
        "n_points": cfg.points,
        "world_size": world,
        "torch": torch.__version__,
    }
    log(f"model {cfg.preset}/{cfg.variant}: {count_parameters(model)} parameters; class weights {weights.numpy().round(3).tolist()}")

    progress = None
    if rank == 0 and cfg.progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn  # noqa: PLC0415

        progress = Progress(
            TextColumn("epoch {task.fields[epoch]}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("loss {task.fields[loss]:.4f}  val mIoU {task.fields[miou]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            transient=False,
        )
        progress.start()
    history = []
    stop = False
    try:
        for epoch in range(start_epoch, cfg.epochs):
            t0 = time.perf_counter()
            train_ds.set_epoch(epoch)
            batches = _batches(len(train_ds), cfg.batch, epoch, cfg.seed, rank, world)
            task = None
            if progress is not None:
                last_m = f"{history[-1]['val']['miou']:.4f}" if history else "-"
                task = progress.add_task("train", total=len(batches), epoch=f"{epoch + 1}/{cfg.epochs}", loss=float("nan"), miou=last_m)
            net.train()
            losses = []
            for b in batches:
                x, y = _collate(train_ds, b)
                logits = net(x)
                loss = F.cross_entropy(logits, y, weight=weights)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                step += 1
                losses.append(float(loss.detach()))
                if task is not None:
                    progress.update(task, advance=1, loss=float(np.mean(losses[-20:])))
                elif rank == 0 and len(losses) % 20 == 0:
                    log(f"  epoch {epoch + 1} batch {len(losses)}/{len(batches)}  loss {np.mean(losses[-20:]):.4f}  {time.perf_counter() - t0:.0f} s")
                if cfg.max_steps and step >= cfg.max_steps:
                    stop = True
                    break
            sched.step()
            loss_t = torch.tensor([float(np.sum(losses)), float(len(losses))], dtype=torch.float64)
            if world > 1:
                import torch.distributed as dist  # noqa: PLC0415

                dist.all_reduce(loss_t)
            val = evaluate_views(model, val_ds, cfg.batch, rank, world)
            rec = {
                "epoch": epoch + 1,
                "step": step,
                "loss": float(loss_t[0] / max(loss_t[1], 1)),
                "lr": opt.param_groups[0]["lr"],
                "val": val,
                "seconds": time.perf_counter() - t0,
            }
            history.append(rec)
            if task is not None:
                progress.update(task, miou=f"{val['miou']:.4f}")
            if rank == 0:
                meta = dict(meta_base, epoch=epoch + 1, step=step, val=val)
                improved = val["miou"] > best
                if improved:
                    best = val["miou"]
                    save_weights(paths["best"], model, dict(meta, best=True))
                save_weights(paths["last"], model, meta)
                ck = {
                    "model": model.state_dict(),
                    "optimizer": opt.state_dict(),
                    "scheduler": sched.state_dict(),
                    "epoch": epoch,
                    "step": step,
                    "best": best,
                    "config": model.config.to_json(),
                    "meta": json.dumps(meta),
                }
                tmp = paths["ckpt"].with_name(paths["ckpt"].name + ".tmp")
                torch.save(ck, tmp)
                os.replace(tmp, paths["ckpt"])
                with open(paths["log"], "a") as fh:
                    fh.write(json.dumps(rec) + "\n")
                log(
                    f"epoch {epoch + 1}: loss {rec['loss']:.4f}  val mIoU {val['miou']:.4f}  OA {val['oa']:.4f}  "
                    f"IoU bg/plate/pin {' / '.join(f'{x:.3f}' for x in val['iou'])}  "
                    f"{rec['seconds']:.0f} s{'  (best)' if improved else ''}"
                )
            if stop:
                break
    finally:
        if progress is not None:
            progress.stop()
    if world > 1:
        import torch.distributed as dist  # noqa: PLC0415

        dist.barrier()
    if init_val is not None:
        log(f"val mIoU moved from {init_val['miou']:.4f} (starting weights) to {best:.4f} (best), "
            f"{best - init_val['miou']:+.4f}")
    best_rec = max(history, key=lambda r: r["val"]["miou"]) if history else None
    if rank == 0:
        report = {
            "init": cfg.init,
            "init_val": init_val,
            "best_epoch": None if best_rec is None else best_rec["epoch"],
            "best_val": None if best_rec is None else best_rec["val"],
            "val_miou_change": None if init_val is None or best_rec is None else best - init_val["miou"],
            "train_scenes": [str(s) for s in tr_scenes],
            "val_scenes": [str(s) for s in va_scenes],
            "mix": mix,
        }
        from ..io import atomic_write  # noqa: PLC0415

        with atomic_write(paths["report"], "w") as fh:
            fh.write(json.dumps(report, indent=2))
    return {
        "init_val_miou": None if init_val is None else init_val["miou"],
        "best_val_miou": best,
        "epochs_run": len(history),
        "history": history,
        "paths": {k: str(v) for k, v in paths.items()},
        "rank": rank,
        "world": world,
    }


def main(argv: list[str] | None = None) -> None:
    """Entry point for ``python -m pinpose.segment.train`` (what torchrun launches)."""
    import argparse  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="python -m pinpose.segment.train", description=__doc__.splitlines()[0])
    defaults = TrainConfig(data="", out="")
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    for name in ("val", "cache_dir", "mix", "synth_data"):
        ap.add_argument(f"--{name.replace('_', '-')}", default=None)
    for name in ("epochs", "batch", "lr_step", "seed", "points", "threads", "max_steps", "synth_seed", "synth_n"):
        ap.add_argument(f"--{name.replace('_', '-')}", type=int, default=getattr(defaults, name))
    for name in ("lr", "lr_gamma", "weight_decay", "val_fraction", "p_fine", "p_plate", "p_background", "coarse_shift_mm",
                 "stray_share_max"):
        ap.add_argument(f"--{name.replace('_', '-')}", type=float, default=getattr(defaults, name))
    ap.add_argument("--stray-returns", dest="stray_prob", type=float, default=defaults.stray_prob)
    ap.add_argument("--preset", default=defaults.preset, choices=sorted(PRESETS))
    ap.add_argument("--variant", default=defaults.variant, choices=["ssg", "msg", "mrg"])
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--normals", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    cfg = TrainConfig(**{k: v for k, v in vars(a).items() if k != "no_progress"}, progress=not a.no_progress)
    try:
        res = train(cfg)
    except PinposeError as exc:
        print(f"error [{exc.code}] {exc.message}", file=sys.stderr)
        raise SystemExit(2) from None
    if res["rank"] == 0:
        print(json.dumps({k: v for k, v in res.items() if k != "history"}))
    if res["world"] > 1:
        import torch.distributed as dist  # noqa: PLC0415

        # leave together: a rank that tears its connections down while another is still writing
        # its report can abort in gloo's teardown (seen once in CI: SIGABRT on rank 1 at exit)
        dist.barrier()
        dist.destroy_process_group()


if __name__ == "__main__":
    main()
