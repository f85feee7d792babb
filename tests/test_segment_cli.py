"""`pinpose train`, `pinpose evaluate-seg`, `pinpose segment` on tiny fake data and tiny models."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from pinpose.cli import app
from pinpose.io import write_ply
from pinpose.segment.fake import make_fake_dataset, make_fake_scene

runner = CliRunner()
TRAIN = ["train", "--preset", "tiny", "--points", "512", "--batch", "2", "--no-progress"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return make_fake_dataset(tmp_path_factory.mktemp("segcli"), 5, seed=9)


@pytest.fixture(scope="module")
def weights(ds, tmp_path_factory):
    out = tmp_path_factory.mktemp("w") / "tiny.safetensors"
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(out), "--epochs", "2", "--seed", "1"])
    assert r.exit_code == 0, r.output
    return out


def test_train_writes_best_last_checkpoint_and_log(weights):
    stem = str(weights)[: -len(".safetensors")]
    for suffix in (".safetensors", ".last.safetensors", ".ckpt.pt", ".log.jsonl"):
        assert os.path.exists(stem + suffix), suffix
    ck = torch.load(stem + ".ckpt.pt", weights_only=True)
    assert ck["epoch"] == 1 and "optimizer" in ck
    log = [json.loads(x) for x in open(stem + ".log.jsonl")]
    assert [r["epoch"] for r in log] == [1, 2] and "miou" in log[0]["val"]


def test_train_resume_and_seed_determinism(ds, weights, tmp_path):
    # resume: two more epochs continue from the checkpoint
    out = tmp_path / "r.safetensors"
    stem = str(weights)[: -len(".safetensors")]
    for suffix in (".safetensors", ".last.safetensors", ".ckpt.pt", ".log.jsonl"):
        shutil.copy(stem + suffix, str(out)[: -len(".safetensors")] + suffix)
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(out), "--epochs", "3", "--seed", "1", "--resume"])
    assert r.exit_code == 0, r.output
    log = [json.loads(x) for x in open(tmp_path / "r.log.jsonl")]
    assert [x["epoch"] for x in log] == [1, 2, 3]
    # same seed -> same weights
    a, b = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    for o in (a, b):
        r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(o), "--epochs", "1", "--seed", "4", "--max-steps", "2"])
        assert r.exit_code == 0, r.output
    from safetensors.torch import load_file

    ta, tb = load_file(a.with_suffix(".last.safetensors")), load_file(b.with_suffix(".last.safetensors"))
    assert ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta)


def test_train_bad_arguments(ds, tmp_path):
    r = runner.invoke(app, ["train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "w.safetensors")])
    assert r.exit_code == 2
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(tmp_path / "w.safetensors"), "--resume"])
    assert r.exit_code == 2 and "checkpoint" in r.output


def test_evaluate_seg(ds, weights, tmp_path):
    r = runner.invoke(app, ["evaluate-seg", "--data", str(ds), "--weights", str(weights), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["scenes"] == 5 and 0 <= s["miou"] <= 1 and len(s["iou"]) == 3
    assert {"clean", "clutter"} <= set(s["by_condition"])
    r = runner.invoke(app, ["evaluate-seg", "--data", str(ds), "--weights", str(weights), "--limit", "1"])
    assert r.exit_code == 0 and "mIoU" in r.stdout


def test_segment_command(weights, tmp_path):
    sc = make_fake_scene(77)
    pts = sc["points"] / 1000.0  # in metres
    pts[::50] = np.nan
    write_ply(tmp_path / "c.ply", pts)
    out = tmp_path / "labels.npy"
    r = runner.invoke(app, ["segment", str(tmp_path / "c.ply"), "--unit", "m", "--weights", str(weights), "--out", str(out)])
    assert r.exit_code == 0, r.output
    lab = np.load(out)
    assert lab.dtype == np.uint8 and len(lab) == np.isfinite(pts).all(1).sum()
    r = runner.invoke(app, ["segment", str(tmp_path / "missing.ply"), "--weights", str(weights), "--out", str(out)])
    assert r.exit_code == 2
    r = runner.invoke(app, ["segment", str(tmp_path / "c.ply"), "--unit", "m", "--weights", str(tmp_path / "no.safetensors"), "--out", str(out)])
    assert r.exit_code == 2 and "FILE_NOT_FOUND" in r.output


def test_torchrun_two_processes(ds, tmp_path):
    torchrun = shutil.which("torchrun") or os.path.join(os.path.dirname(sys.executable), "torchrun")
    if not os.path.exists(torchrun):
        pytest.skip("torchrun not installed")
    out = tmp_path / "ddp.safetensors"
    cmd = [torchrun, "--standalone", "--nproc_per_node", "2", "-m", "pinpose.segment.train", "--data", str(ds),
           "--out", str(out), "--epochs", "1", "--preset", "tiny", "--points", "512", "--batch", "1", "--no-progress"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["world"] == 2 and out.exists()


def test_train_init_fine_tunes_from_weights_and_reports_the_move(ds, weights, tmp_path):
    from pinpose.segment.train import TrainConfig, train

    out = tmp_path / "ft.safetensors"
    res = train(TrainConfig(data=str(ds), out=str(out), epochs=1, batch=2, points=512, preset="tiny", seed=2,
                            init=str(weights), progress=False, max_steps=2))
    assert 0.0 <= res["init_val_miou"] <= 1.0 and res["best_val_miou"] >= 0.0
    assert out.exists()
    r = runner.invoke(app, [*TRAIN, "--data", str(ds), "--out", str(tmp_path / "x.safetensors"), "--epochs", "1",
                            "--init", str(weights), "--preset", "small", "--max-steps", "1"])
    assert r.exit_code == 2 and "different model" in r.output  # a small model cannot start from tiny weights
