"""Data generation throughput: samples/s with one and with two workers on default procedural houses, and
where the time goes (viewpoints + navigation grid, paths, rendering views, maps, encoding). Prints JSON.

    python bench/datagen.py --scenes 4
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def run(workers: int, scenes: str, overrides: list[str]) -> dict:
    from ego2map.config import load_config
    from ego2map.dataset.config import DataConfig
    from ego2map.dataset.pipeline import generate
    from ego2map.scenes.specs import parse_scenes

    cfg = load_config(DataConfig, None, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        manifest = generate(Path(tmp), parse_scenes(scenes), [], cfg, workers=workers, progress=False)
        wall = time.perf_counter() - start
        records = [json.loads(p.read_text()) for p in Path(tmp).glob("parts/*/*.json")]
    samples = manifest["splits"]["train"]["samples"]
    stages: dict[str, float] = {}
    for r in records:
        for k, v in r.get("stage_seconds", {}).items():
            stages[k] = stages.get(k, 0.0) + v
    total = sum(stages.values()) or 1.0
    return {"workers": workers, "samples": samples, "seconds": round(wall, 1),
            "samples_per_s": round(samples / wall, 2), "samples_per_s_per_worker": round(samples / wall / workers, 2),
            "stage_share": {k: round(v / total, 3) for k, v in stages.items()},
            "stage_seconds_per_sample": {k: round(v / max(samples, 1), 4) for k, v in stages.items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=4, help="procedural houses 0..N-1")
    p.add_argument("--max-points", type=int, default=40, help="viewpoints per house (the paper caps at 500)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="DataConfig overrides")
    args = p.parse_args()
    overrides = [f"viewpoints.max_points={args.max_points}", *args.set]
    spec = f"procedural:0-{args.scenes - 1}"
    results = [run(w, spec, overrides) for w in (1, 2)]
    print(json.dumps({"scenes": spec, "overrides": overrides, "runs": results,
                      "speedup_2_workers": round(results[1]["samples_per_s"] / results[0]["samples_per_s"], 2)}))


if __name__ == "__main__":
    main()
