"""Training data loader throughput: samples/s of `make_loader` on a dataset folder, or on a small one generated
into a temporary folder (320×320 views, as for pre-training) when none is given. Prints JSON.

    python bench/loader.py --data runs/data --img-size 224 --map-img-size 224 --batch 32 --workers 2
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def measure(data: Path, split: str, img_size: int, map_img_size: int, batch: int, workers: int,
            epochs: int) -> dict:
    """Time ``epochs`` passes; the steady rate leaves out each epoch's first batch (worker start-up and the
    shuffle buffer's fill)."""
    from ego2map.train.data import DataOptions, make_loader

    opts = DataOptions(img_size=img_size, map_img_size=map_img_size, batch_size=batch, workers=workers)
    samples = steady_samples = 0
    steady_seconds = first_seconds = 0.0
    start = time.perf_counter()
    for epoch in range(epochs):
        tick = time.perf_counter()
        for i, b in enumerate(make_loader(data, split, opts, epoch=epoch)):
            now, n = time.perf_counter(), len(b["key"])
            samples += n
            if i == 0:
                first_seconds += now - tick
            else:
                steady_samples += n
                steady_seconds += now - tick
            tick = now
    wall = time.perf_counter() - start
    return {"split": split, "img_size": img_size, "map_img_size": map_img_size, "batch": batch, "workers": workers,
            "epochs": epochs, "samples": samples, "seconds": round(wall, 2),
            "samples_per_s": round(samples / wall, 1),
            "steady_samples_per_s": round(steady_samples / steady_seconds, 1) if steady_seconds else None,
            "first_batch_s": round(first_seconds / epochs, 3)}


def generate_small(out: Path, scenes: int, overrides: list[str]) -> None:
    from ego2map.config import load_config
    from ego2map.dataset.config import DataConfig
    from ego2map.dataset.pipeline import generate
    from ego2map.scenes.specs import parse_scenes

    cfg = load_config(DataConfig, None, overrides)
    generate(out, parse_scenes(f"procedural:0-{scenes - 1}"), [], cfg, workers=2, progress=False)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, help="a dataset folder (default: generate a small one)")
    p.add_argument("--split", default="train")
    p.add_argument("--img-size", type=int, default=224)
    p.add_argument("--map-img-size", type=int, default=224)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--epochs", type=int, default=3)
    p.add_argument("--scenes", type=int, default=4, help="procedural houses to generate when --data is not given")
    p.add_argument("--set", action="append", default=["viewpoints.max_points=40", "shard_size=100"],
                   metavar="KEY=VALUE", help="DataConfig overrides for the generated dataset")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            data = Path(tmp)
            generate_small(data, args.scenes, args.set)
        result = measure(data, args.split, args.img_size, args.map_img_size, args.batch, args.workers, args.epochs)
    print(json.dumps({"data": str(args.data) if args.data else f"generated: {args.scenes} scenes, {args.set}",
                      **result}))


if __name__ == "__main__":
    main()
