import csv
import itertools
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
import torch.multiprocessing as mp

from ego2map.config import load_config
from ego2map.dataset.config import DataConfig
from ego2map.dataset.pipeline import generate
from ego2map.errors import ConfigError
from ego2map.scenes.specs import parse_scenes
from ego2map.train.config import TrainConfig
from ego2map.train.distributed import DistInfo
from ego2map.train.loop import Trainer, lr_lambda

# A model small enough to train a few steps in seconds on two cores.
TINY = ["model.rgbd_vit=vit_tiny_patch16_224", "model.map_vit=vit_tiny_patch16_224", "model.img_size=32",
        "model.map_img_size=32", "model.rgbd_width=48", "model.rgbd_depth=2", "model.rgbd_heads=2",
        "model.patch=8", "model.map_width=48", "model.map_depth=2", "model.map_heads=2", "model.map_patch=8",
        "model.embed_dim=32", "model.map_trainable_blocks=1", "data.img_size=32", "data.map_img_size=32",
        "data.batch_size=4", "data.workers=0", "optim.warmup_steps=2", "log_every=1"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2m")
    cfg = load_config(DataConfig, None, ["view_width=48", "map_frame_size=32", "viewpoints.max_points=10",
                                         "shard_size=6", "map_turn_deg=90", "house.rooms=[3, 4]"])
    generate(out, parse_scenes("procedural:0-1"), parse_scenes("procedural:100"), cfg, progress=False)
    return out


def test_warmup_then_cosine():
    values = [lr_lambda(s, 10, 110, 0.1) for s in range(0, 111)]
    assert values[0] == pytest.approx(0.1) and values[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in itertools.pairwise(values[10:]))
    assert values[110] == pytest.approx(0.1) and values[60] == pytest.approx(0.55)


def _rows(path):
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if k != "samples_per_s"} for r in csv.DictReader(fh)]


def test_kill_and_resume_repeats_the_losses_exactly(data, tmp_path):
    base = [*TINY, "steps=12", "checkpoint_every=4"]
    Trainer(load_config(TrainConfig, None, base), data, tmp_path / "whole").fit(progress=False)
    cmd = [sys.executable, "-m", "ego2map.cli", "train", "--data", str(data), "--out", str(tmp_path / "cut"),
           "--no-progress", *base]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoint = tmp_path / "cut" / "checkpoints" / "step-0000004.pt"
    deadline = time.time() + 300
    while time.time() < deadline and not checkpoint.exists() and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert checkpoint.exists()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    whole, cut = _rows(tmp_path / "whole" / "metrics.csv"), _rows(tmp_path / "cut" / "metrics.csv")
    assert len(whole) == 12 and whole == cut


def _batch(seed: int, n: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    rgb = lambda: torch.randn(n, 3, 32, 32, generator=g)  # noqa: E731
    depth = lambda: torch.rand(n, 1, 32, 32, generator=g)  # noqa: E731
    batch = {f"{v}_{kind}": (rgb() if kind == "rgb" else depth()) for v in ("src", "tgt", "ang0", "ang1")
             for kind in ("rgb", "depth")}
    batch |= {"map": rgb(), "angle": torch.rand(n, generator=g) * 6 - 3,
              "explorable": torch.rand(n, 4, generator=g) * 4}
    return batch


def _ddp_worker(rank: int, data, out, port: int) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE="2",
                      LOCAL_RANK=str(rank))
    torch.distributed.init_process_group("gloo", rank=rank, world_size=2)
    trainer = Trainer(load_config(TrainConfig, None, [*TINY, "steps=3"]), data, out,
                      DistInfo(rank, 2, rank, torch.device("cpu")))
    for step in range(3):
        full = _batch(step, 8)
        trainer.train_step({k: v[4 * rank : 4 * rank + 4] for k, v in full.items()})
    if rank == 0:
        torch.save(trainer.model.state_dict(), out / "ddp.pt")
    torch.distributed.destroy_process_group()


def test_resuming_with_other_settings_names_what_changed(data, tmp_path):
    Trainer(load_config(TrainConfig, None, [*TINY, "steps=2"]), data, tmp_path / "run").fit(progress=False)
    other = Trainer(load_config(TrainConfig, None, [*TINY, "steps=3", "optim.lr=1e-3"]), data, tmp_path / "run")
    with pytest.raises(ConfigError, match=r"\(optim\.lr, steps differ\)"):
        other.resume()


def test_two_process_ddp_equals_one_process_on_the_whole_batch(data, tmp_path):
    mp.spawn(_ddp_worker, args=(data, tmp_path, 29500 + os.getpid() % 1000), nprocs=2, join=True)
    single = Trainer(load_config(TrainConfig, None, [*TINY, "steps=3", "data.batch_size=8"]), data, tmp_path / "one",
                     DistInfo(0, 1, 0, torch.device("cpu")))
    for step in range(3):
        single.train_step(_batch(step, 8))
    ddp = torch.load(tmp_path / "ddp.pt", weights_only=True)
    changed = 0
    for name, p in single.model.state_dict().items():
        torch.testing.assert_close(ddp[name], p, atol=1e-5, rtol=1e-5, msg=name)
        changed += 1
    assert changed > 10


def test_torchrun_two_processes_on_cpu(data, tmp_path):
    # The standard launcher, as users run it: gloo on CPU, rank 0 writes metrics and checkpoints.
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "ego2map.cli",
           "train", "--data", str(data), "--out", str(out), "--no-progress", *TINY, "steps=2", "data.batch_size=2"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    assert [int(r["step"]) for r in _rows(out / "metrics.csv")] == [1, 2]
    assert (out / "checkpoints" / "last.pt").is_file() and "trained 2/2 steps" in done.stdout
