"""The training loop: AdamW, warm-up + cosine, clipping, bf16 autocast on GPU, checkpoints and exact resume.

A checkpoint holds the model, optimiser, scheduler, step and RNG states; the data position follows from the
step (the loader is deterministic per epoch and can skip batches), so a resumed run repeats the uninterrupted
run's losses exactly on the CPU. Metrics go to ``metrics.csv`` and TensorBoard (``tb/``) on rank 0.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path

import torch
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from ego2map.dataset.inspect import read_manifest
from ego2map.errors import ConfigError
from ego2map.model.ego2map import Ego2MapModel
from ego2map.train.config import TrainConfig
from ego2map.train.data import make_loader
from ego2map.train.distributed import DistInfo, all_gather_with_grad, init_distributed

CHECKPOINT = "last.pt"
METRICS = ("step", "epoch", "lr", "loss", "loss_contrastive", "loss_angular", "loss_explorable", "acc_i2m",
           "acc_m2i", "samples_per_s")


def lr_lambda(step: int, warmup: int, total: int, min_ratio: float) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay to ``min_ratio`` at ``total``."""
    if step < warmup:
        return (step + 1) / max(1, warmup)
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def _to(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


def _atomic_save(obj: dict, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _changed_keys(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested config dicts."""
    keys = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            keys += _changed_keys(a, b, f"{prefix}{key}.")
        elif a != b:
            keys.append(f"{prefix}{key}")
    return keys


class Trainer:
    """Trains an `Ego2MapModel` on a dataset folder into ``out`` (checkpoints, metrics, config)."""

    def __init__(self, cfg: TrainConfig, data: str | Path, out: str | Path, dist: DistInfo | None = None) -> None:
        self.cfg, self.data, self.out = cfg, Path(data), Path(out)
        self.dist = dist or init_distributed()
        manifest = read_manifest(self.data)
        train_samples = manifest["splits"].get("train", {}).get("samples", 0)
        global_batch = cfg.data.batch_size * self.dist.world_size
        self.steps_per_epoch = train_samples // global_batch
        if self.steps_per_epoch == 0:
            raise ConfigError(f"{data} has {train_samples} training samples, fewer than one batch of "
                              f"{global_batch}; lower data.batch_size or generate more data")
        self.total_steps = cfg.steps or math.ceil(cfg.epochs * self.steps_per_epoch)
        torch.manual_seed(cfg.seed)
        # A checkpoint will overwrite the weights: the pretrained files need not be read (nor still exist).
        model = Ego2MapModel(cfg.model, load_weights=not self.checkpoint_path.is_file()).to(self.dist.device)
        self.model = model
        if self.dist.world_size > 1:
            model.gather = all_gather_with_grad
            self.ddp = DistributedDataParallel(model)
        else:
            self.ddp = model
        o = cfg.optim
        self.optimizer = torch.optim.AdamW(model.parameter_groups(o.weight_decay), lr=o.lr, betas=o.betas, eps=o.eps)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: lr_lambda(s, o.warmup_steps, self.total_steps, o.min_lr_ratio))
        self.step = 0
        use_bf16 = cfg.precision == "bf16" or (cfg.precision == "auto" and self.dist.device.type == "cuda")
        self.autocast = torch.autocast(self.dist.device.type, dtype=torch.bfloat16, enabled=use_bf16)

    # -- checkpoints ------------------------------------------------------------------------------------------

    @property
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoints" / CHECKPOINT

    def save(self) -> None:
        if not self.dist.is_main:
            return
        self.checkpoint_path.parent.mkdir(parents=True, exist_ok=True)
        state = {
            "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(), "step": self.step, "total_steps": self.total_steps,
            "rng_cpu": torch.get_rng_state(), "config": json.dumps(asdict(self.cfg)),
        }
        if torch.cuda.is_available():
            state["rng_cuda"] = torch.cuda.get_rng_state_all()
        step_file = self.checkpoint_path.with_name(f"step-{self.step:07d}.pt")
        _atomic_save(state, step_file)
        # last.pt is the same file under a second name: written once, switched atomically.
        tmp = self.checkpoint_path.with_name(f".{CHECKPOINT}.link{os.getpid()}")
        tmp.unlink(missing_ok=True)
        os.link(step_file, tmp)
        os.replace(tmp, self.checkpoint_path)

    def resume(self) -> bool:
        """Load the last checkpoint if there is one; refuses one made with another configuration."""
        if not self.checkpoint_path.is_file():
            return False
        state = torch.load(self.checkpoint_path, map_location="cpu", weights_only=True)
        if state["config"] != json.dumps(asdict(self.cfg)) or state["total_steps"] != self.total_steps:
            # Through JSON both sides, so that tuples and the lists they were saved as compare equal.
            changed = _changed_keys(json.loads(state["config"]), json.loads(json.dumps(asdict(self.cfg))))
            changed = changed or ["the dataset's size and so the total steps"]
            raise ConfigError(f"{self.out} holds a run with another configuration ({', '.join(changed[:4])} "
                              "differ); rerun with the run's own settings to resume, or use a new --out")
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.step = int(state["step"])
        torch.set_rng_state(state["rng_cpu"])
        if "rng_cuda" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["rng_cuda"])
        return True

    # -- the loop ---------------------------------------------------------------------------------------------

    def train_step(self, batch: dict) -> dict[str, float]:
        """One optimiser step on ``batch``; returns the logged values."""
        self.ddp.train()
        with self.autocast:
            out = self.ddp(_to(batch, self.dist.device))
        self.optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        if self.cfg.optim.clip_grad > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.optim.clip_grad)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        return {k: float(v.detach()) for k, v in out.items() if k in METRICS and torch.is_tensor(v)}

    def _metrics_writer(self):
        path = self.out / "metrics.csv"
        rows = []
        if path.is_file():
            # Keep the rows up to the checkpoint's step: later ones belong to the interrupted run.
            with open(path, newline="") as fh:
                rows = [r for r in csv.DictReader(fh) if int(r["step"]) <= self.step]
        fh = open(path, "w", newline="")  # noqa: SIM115 - held open for the whole run
        writer = csv.DictWriter(fh, fieldnames=METRICS)
        writer.writeheader()
        writer.writerows(rows)
        return fh, writer

    def fit(self, progress: bool = True) -> dict[str, float]:
        """Train until ``total_steps``; returns the last logged metrics."""
        self.out.mkdir(parents=True, exist_ok=True)
        self.resume()
        main = self.dist.is_main
        if main:
            (self.out / "config.json").write_text(json.dumps(asdict(self.cfg), indent=1))
        fh, writer, tb = (None, None, None)
        if main:
            fh, writer = self._metrics_writer()
            from torch.utils.tensorboard import SummaryWriter

            tb = SummaryWriter(str(self.out / "tb"))
        bar = tqdm(total=self.total_steps, initial=self.step, desc="train", disable=not (progress and main))
        last: dict[str, float] = {}
        tick, seen = time.perf_counter(), 0
        try:
            while self.step < self.total_steps:
                epoch, skip = divmod(self.step, self.steps_per_epoch)
                loader = make_loader(self.data, "train", self.cfg.data, epoch=epoch, skip_batches=skip,
                                     rank=self.dist.rank, world_size=self.dist.world_size)
                for batch in loader:
                    values = self.train_step(batch)
                    seen += self.cfg.data.batch_size * self.dist.world_size
                    bar.update()
                    if main and (self.step % self.cfg.log_every == 0 or self.step == self.total_steps):
                        now = time.perf_counter()
                        values |= {"step": self.step, "epoch": epoch, "lr": self.scheduler.get_last_lr()[0],
                                   "samples_per_s": seen / (now - tick)}
                        tick, seen = now, 0
                        writer.writerow(values)
                        fh.flush()
                        for k, v in values.items():
                            if k not in ("step", "epoch"):
                                tb.add_scalar(k, v, self.step)
                        bar.set_postfix(loss=f"{values['loss']:.3f}")
                        last = values
                    if self.step % self.cfg.checkpoint_every == 0 or self.step == self.total_steps:
                        self.save()
                    if self.step >= self.total_steps or self.step % self.steps_per_epoch == 0:
                        break
        finally:
            bar.close()
            if main:
                fh.close()
                tb.close()
        return last
