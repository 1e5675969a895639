"""Training samples/s of the trainer on a preset (default cpu-small) beside bare timm ViTs doing the same
forward/backward work: per sample, four views through a ViT of the RGBD encoder's size (4-channel input) and
one map through a ViT of the map encoder's size, AdamW steps, no project code in the timed loop. Prints JSON.

    python bench/train_throughput.py --steps 20
    python bench/train_throughput.py --config configs/paper.yaml --steps 200 --device cuda   # on a GPU

Both loops use the same batches of random tensors (the loader is measured by bench/loader.py), the same
batch size, precision (bf16 autocast on CUDA) and optimiser.
"""

from __future__ import annotations

import argparse
import json
import time

import torch


def _timed(step, n: int, device: torch.device) -> float:
    for _ in range(2):  # warm-up
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(n):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/cpu-small.yaml")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--batch", type=int, help="override the preset's per-process batch size")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = p.parse_args()

    import timm

    from ego2map.config import load_config
    from ego2map.model.ego2map import Ego2MapModel
    from ego2map.train.config import TrainConfig

    # Throughput does not depend on the starting weights; random ones need no files.
    overrides = ["model.init=random", *([f"data.batch_size={args.batch}"] if args.batch else [])]
    cfg = load_config(TrainConfig, args.config, overrides)
    device = torch.device(args.device)
    m, b = cfg.model, cfg.data.batch_size
    bf16 = device.type == "cuda"
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    batch = {f"{v}_{k}": torch.randn(b, 3 if k == "rgb" else 1, m.img_size, m.img_size, generator=g)
             for v in ("src", "tgt", "ang0", "ang1") for k in ("rgb", "depth")}
    batch |= {"map": torch.randn(b, 3, m.map_img_size, m.map_img_size, generator=g),
              "angle": torch.rand(b, generator=g) * 6 - 3, "explorable": torch.rand(b, 4, generator=g) * 4}
    batch = {k: v.to(device) for k, v in batch.items()}

    model = Ego2MapModel(m, load_weights=False).to(device)
    opt = torch.optim.AdamW(model.parameter_groups(cfg.optim.weight_decay), lr=1e-4)

    def ours() -> None:
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            loss = model(batch)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    # The bare loop: plain timm ViTs of the same sizes, built from the encoders' own timm configuration.
    rgbd_vit, map_vit = model.rgbd.vit, model.map_encoder.vit
    bare_rgbd = timm.models.vision_transformer.VisionTransformer(
        img_size=m.img_size, patch_size=rgbd_vit.patch_embed.patch_size, in_chans=4,
        embed_dim=rgbd_vit.embed_dim, depth=len(rgbd_vit.blocks), num_heads=rgbd_vit.blocks[0].attn.num_heads,
        num_classes=0).to(device)
    bare_map = timm.models.vision_transformer.VisionTransformer(
        img_size=m.map_img_size, patch_size=map_vit.patch_embed.patch_size, in_chans=3,
        embed_dim=map_vit.embed_dim, depth=len(map_vit.blocks), num_heads=map_vit.blocks[0].attn.num_heads,
        num_classes=0).to(device)
    for i, block in enumerate(bare_map.blocks):
        block.requires_grad_(i >= len(bare_map.blocks) - m.map_trainable_blocks)
    bare_params = [p for p in (*bare_rgbd.parameters(), *bare_map.parameters()) if p.requires_grad]
    bare_opt = torch.optim.AdamW(bare_params, lr=1e-4)
    views = torch.cat([torch.cat([batch[f"{v}_rgb"], batch[f"{v}_depth"]], 1) for v in ("src", "tgt", "ang0", "ang1")])

    def bare() -> None:
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            loss = bare_rgbd(views).float().square().mean() + bare_map(batch["map"]).float().square().mean()
        bare_opt.zero_grad(set_to_none=True)
        loss.backward()
        bare_opt.step()

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    ours_s = _timed(ours, args.steps, device)
    peak = torch.cuda.max_memory_allocated() / 2**30 if device.type == "cuda" else None
    bare_s = _timed(bare, args.steps, device)
    print(json.dumps({
        "config": args.config, "device": str(device), "gpu": torch.cuda.get_device_name() if bf16 else None,
        "batch": b, "img_size": m.img_size, "map_img_size": m.map_img_size, "steps": args.steps,
        "trainer_samples_per_s": round(args.steps * b / ours_s, 2),
        "bare_timm_samples_per_s": round(args.steps * b / bare_s, 2),
        "ratio": round(bare_s / ours_s, 3), "peak_gpu_memory_gib": round(peak, 2) if peak else None,
        "threads": torch.get_num_threads(),
    }))


if __name__ == "__main__":
    main()
