"""Training batches from the shards: a deterministic, resumable WebDataset pipeline.

Every epoch is planned up front from the manifest's shard counts, so the plan (not timing) fixes which samples
each rank and each DataLoader worker reads, in which order, and how they are batched:

* the split's shards, in manifest order or (training) shuffled with a per-epoch seed, form one stream of
  samples; each rank takes a contiguous run of it, each worker a contiguous run of its rank's run, both cut
  at sample (not shard) granularity. WebDataset's own ``split_by_node``/``split_by_worker`` deal out whole
  shards, which leaves ranks with unequal batch counts (a DDP step would wait forever for the short rank);
  here, with ``drop_last``, every rank gets exactly ``samples // (world_size × batch_size)`` full batches;
* a worker owns every ``workers``-th batch of its rank (batch ``g`` is worker ``g % workers``'s batch
  ``g // workers``), which is exactly the order in which a DataLoader collects batches round-robin from its
  workers. Skipping ``k`` batches makes each worker drop its share of the first ``k`` before decoding and
  rotates the worker roles so that the DataLoader's first worker yields batch ``k``;
* the shuffle buffer's seed comes from (seed, epoch, rank, worker) and each sample's augmentation from
  (seed, epoch, key), never from global RNG state, so the same (seed, epoch) gives the same batches, and a
  skipped stream is exactly the tail of the full one.

The mirror augmentation is exact, not approximate. Reflect the whole world in the vertical plane through the
source position that contains the source heading. The reflected world is as valid a house as the real one
(the agent, a cylinder, and its collision rules are symmetric), and in it:

* every camera (pinhole, centred principal point) sees the left-right mirror image of what it saw, in RGB
  and in z-depth: src, tgt, ang0 and ang1 are flipped left-right;
* the map is rotated so that the source heading points up, so that plane is the source's column of the map:
  the map, path included, is flipped left-right about the source. The stored grid has an even size with the
  source at the centre of cell (size/2, size/2), half a cell off the image centre, so the drawn map is
  cropped by its first row and column to put the source exactly at the centre; then a plain flip of the
  image is the mirror about the source;
* headings are reflected (θ ↦ 2θ_src − θ), so the angular offset θ1 − θ0 changes sign (turning left
  becomes turning right), wrapped back into [−π, π);
* explorable distances are lengths along reflected rays in a reflected world: unchanged.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import random
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
import webdataset as wds
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from ego2map.dataset.inspect import read_manifest
from ego2map.dataset.semantic_map import draw_map
from ego2map.dataset.shards import VIEWS, decode_sample
from ego2map.errors import ConfigError, Ego2MapError
from ego2map.sim.agent import wrap_angle

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
_GRAY = (0.299, 0.587, 0.114)  # ITU-R 601 luma, as torchvision's colour jitter uses


@dataclass(frozen=True)
class DataOptions:
    """How shards become batches: sizes, workers, shuffling, the paper's map ablations and augmentation."""

    img_size: int = 224
    map_img_size: int = 224
    batch_size: int = 32
    workers: int = 2  # DataLoader worker processes; 0 reads in the main process
    shuffle_buffer: int = 1000
    seed: int = 0
    map_semantics: bool = True  # False: object classes drawn as plain obstacles
    map_space: bool = True  # False: no free floor or obstacles, only objects and the path
    map_path: bool = True  # False: no path (and with it no target)
    augment: bool = True  # training only: colour jitter per view, a consistent mirror per sample
    mirror_prob: float = 0.5
    jitter: float = 0.4  # brightness, contrast and saturation factors are drawn from [1 − jitter, 1 + jitter]
    max_depth: float = 5.0  # depth is divided by this, so it lies in [min_depth / max_depth, 1]
    rgb_mean: tuple[float, float, float] = CLIP_MEAN
    rgb_std: tuple[float, float, float] = CLIP_STD

    def __post_init__(self) -> None:
        if min(self.img_size, self.map_img_size, self.batch_size, self.shuffle_buffer) < 1 or self.workers < 0:
            raise ConfigError("data: img_size, map_img_size, batch_size and shuffle_buffer must be ≥ 1, workers ≥ 0")
        if not (0.0 <= self.mirror_prob <= 1.0 and 0.0 <= self.jitter < 1.0 and self.max_depth > 0):
            raise ConfigError("data: mirror_prob must lie in [0, 1], jitter in [0, 1) and max_depth be > 0")
        if len(self.rgb_mean) != 3 or len(self.rgb_std) != 3 or min(self.rgb_std) <= 0:
            raise ConfigError("data: rgb_mean and rgb_std need three values each, std > 0")


def _seed(*parts: object) -> int:
    """A 64-bit seed from ``parts``; unlike ``hash()``, the same in every process."""
    return int.from_bytes(hashlib.blake2b(repr(parts).encode(), digest_size=8).digest(), "little")


# -- the plan of an epoch -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Piece:
    """Samples [begin, end) of one shard."""

    url: str
    begin: int
    end: int


@dataclass(frozen=True)
class _Role:
    """What one DataLoader worker reads: its pieces in order, its shuffle seed and how many samples it skips."""

    pieces: tuple[_Piece, ...]
    shuffle_seed: int | None
    skip: int


def _run(total: int, parts: int, index: int) -> tuple[int, int]:
    """[start, stop) of run ``index`` when ``total`` items are cut into ``parts`` contiguous runs, the first
    ``total % parts`` one longer."""
    q, r = divmod(total, parts)
    start = index * q + min(index, r)
    return start, start + q + (index < r)


def _pieces(urls: Sequence[str], counts: Sequence[int], start: int, stop: int) -> tuple[_Piece, ...]:
    """The pieces of shards that hold samples [start, stop) of the stream of ``urls`` in order."""
    out, offset = [], 0
    for url, count in zip(urls, counts):
        lo, hi = max(start, offset), min(stop, offset + count)
        if lo < hi:
            out.append(_Piece(url, lo - offset, hi - offset))
        offset += count
    return tuple(out)


def _plan(urls: Sequence[str], counts: Sequence[int], batch: int, workers: int, rank: int, world_size: int,
          drop_last: bool, skip_batches: int, shuffle_seed: int | None) -> tuple[list[_Role], int]:
    """The DataLoader workers' roles for one rank's epoch, and the rank's batches in the whole epoch."""
    total = sum(counts)
    if drop_last:  # every rank the same number of full batches
        per_rank = total // world_size
        start, n_batches = rank * per_rank, per_rank // batch
        used = n_batches * batch
    else:
        start, stop = _run(total, world_size, rank)
        used = stop - start
        n_batches = math.ceil(used / batch)
    # Worker w owns batches w, w + workers, …; the one owning the last batch also owns its shortfall.
    lengths = [batch * (b - a) for a, b in (_run(n_batches, workers, w) for w in range(workers))]
    if n_batches:
        lengths[(n_batches - 1) % workers] -= n_batches * batch - used
    k = min(skip_batches, n_batches)
    roles = []
    for w in range(workers):
        lo = start + sum(lengths[:w])
        seed = None if shuffle_seed is None else _seed(shuffle_seed, rank, w)
        roles.append(_Role(_pieces(urls, counts, lo, lo + lengths[w]), seed, batch * max(0, -(-(k - w) // workers))))
    # The DataLoader asks its workers round-robin from worker 0; batch k must come first.
    return [roles[(i + k) % workers] for i in range(workers)], n_batches


# -- samples and batches --------------------------------------------------------------------------------------


def _read(pieces: Sequence[_Piece]) -> Iterator[dict]:
    """Raw samples (field -> bytes, plus ``__key__``) of the pieces, in order."""
    for piece in pieces:
        n = 0
        for sample in itertools.islice(wds.tarfile_samples([{"url": piece.url}]), piece.begin, piece.end):
            n += 1
            yield sample
        if n < piece.end - piece.begin:
            raise Ego2MapError(f"{piece.url} holds fewer samples than manifest.json says; regenerate the dataset")


def _resize(x: torch.Tensor, size: int) -> torch.Tensor:
    """(N, C, h, w) to (N, C, size, size), antialiased; uint8 images stay uint8 (torch's fast path for them)."""
    if x.shape[-2:] == (size, size):
        return x
    return F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)


def _to_unit(images: np.ndarray, size: int) -> torch.Tensor:
    """(N, h, w, 3) uint8 images as (N, 3, size, size) floats in [0, 1]."""
    return _resize(torch.from_numpy(images).permute(0, 3, 1, 2), size).float().div_(255)


def _gray(x: torch.Tensor) -> torch.Tensor:
    return (x[:, 0:1] * _GRAY[0]).add_(x[:, 1:2], alpha=_GRAY[1]).add_(x[:, 2:3], alpha=_GRAY[2])


def _color_jitter(rgb: torch.Tensor, factors: np.ndarray) -> torch.Tensor:
    """Brightness, contrast then saturation of (N, 3, H, W) images in [0, 1]; ``factors`` is (3, N)."""
    b, c, s = (torch.as_tensor(f, dtype=rgb.dtype).view(-1, 1, 1, 1) for f in factors)
    x = (rgb * b).clamp_(0, 1)
    mean = _gray(x).mean(dim=(1, 2, 3), keepdim=True)
    x = x.mul_(c).add_((1 - c) * mean).clamp_(0, 1)
    gray = _gray(x)
    return x.mul_(s).add_((1 - s) * gray).clamp_(0, 1)


def _normalize(x: torch.Tensor, mean: Sequence[float], std: Sequence[float]) -> torch.Tensor:
    return x.sub_(x.new_tensor(mean).view(3, 1, 1)).div_(x.new_tensor(std).view(3, 1, 1))


def map_image(labels: np.ndarray, path_rc: np.ndarray | None, opts: DataOptions) -> np.ndarray:
    """The (size − 1)² uint8 map image of a stored grid and path, with the ablation switches of ``opts``; the
    first row and column are cut off so that the source lies exactly at the image centre.

    The path is drawn about two pixels wide at the encoder's input size (an odd number of cells, at least 3):
    a 3-cell line on a 240-cell map shrunk to 64 pixels would fade to a faint sub-pixel trace.
    """
    cells_per_pixel = (len(labels) - 1) / opts.map_img_size
    width = max(3, 2 * round(cells_per_pixel) + 1)
    image = draw_map(labels, path_rc if opts.map_path else None, semantics=opts.map_semantics, space=opts.map_space,
                     path_width=width)
    return image[1:, 1:]


def prepare_sample(raw: dict, opts: DataOptions, augment_seed: int | None) -> dict:
    """Tensors of one raw sample (field -> bytes, ``__key__``); augmented when ``augment_seed`` is not None."""
    s = decode_sample(raw)
    meta = s["meta"]
    rgb = _to_unit(np.stack([s[f"{v}_rgb"] for v in VIEWS]), opts.img_size)
    depth = _resize(torch.from_numpy(np.stack([s[f"{v}_depth"] for v in VIEWS]))[:, None], opts.img_size)
    depth /= opts.max_depth
    map_ = _to_unit(map_image(s["map_labels"], np.asarray(meta["path"], np.float64), opts)[None], opts.map_img_size)[0]
    angle = float(meta["angular_offset"])
    if augment_seed is not None:
        rng = np.random.default_rng(augment_seed)
        if rng.random() < opts.mirror_prob:
            rgb, depth, map_ = rgb.flip(-1), depth.flip(-1), map_.flip(-1)
            angle = wrap_angle(-angle)
        if opts.jitter > 0:
            rgb = _color_jitter(rgb, rng.uniform(1 - opts.jitter, 1 + opts.jitter, size=(3, len(VIEWS))))
    rgb = _normalize(rgb, opts.rgb_mean, opts.rgb_std)
    out = {"key": raw["__key__"], "map": _normalize(map_, opts.rgb_mean, opts.rgb_std),
           "angle": torch.tensor(angle, dtype=torch.float32),
           "explorable": torch.tensor([meta["explorable"][v] for v in VIEWS], dtype=torch.float32)}
    for i, v in enumerate(VIEWS):
        out[f"{v}_rgb"], out[f"{v}_depth"] = rgb[i], depth[i]
    return out


def _collate(samples: list[dict]) -> dict:
    return {k: [s[k] for s in samples] if k == "key" else torch.stack([s[k] for s in samples]) for k in samples[0]}


class _Batches(IterableDataset):
    """One rank's batches of one epoch; each DataLoader worker plays the role the plan gives its id."""

    def __init__(self, roles: list[_Role], opts: DataOptions, epoch: int, augment: bool, length: int) -> None:
        super().__init__()
        self.roles, self.opts, self.epoch, self.augment, self.length = roles, opts, epoch, augment, length

    def __len__(self) -> int:
        return self.length

    def _prepare(self, raw: dict) -> dict:
        seed = _seed(self.opts.seed, self.epoch, raw["__key__"]) if self.augment else None
        return prepare_sample(raw, self.opts, seed)

    def __iter__(self) -> Iterator[dict]:
        info = get_worker_info()
        role = self.roles[info.id if info is not None else 0]
        size = self.opts.shuffle_buffer
        return iter(wds.DataPipeline(
            partial(_read, role.pieces),
            None if role.shuffle_seed is None else wds.shuffle(size, initial=size, seed=role.shuffle_seed),
            wds.slice(role.skip, None),
            partial(map, self._prepare),  # not wds.map, which adds __key__ to the result
            wds.batched(self.opts.batch_size, collation_fn=_collate, partial=True),
        ))


class Loader:
    """The batches of one rank's epoch from ``skip_batches`` on; ``len`` counts them.

    ``samples`` is the split's sample count (manifest), ``epoch_batches`` this rank's batches in the whole
    epoch.
    """

    def __init__(self, dataset: _Batches, workers: int, samples: int, epoch_batches: int) -> None:
        self.samples, self.epoch_batches = samples, epoch_batches
        self._loader = DataLoader(dataset, batch_size=None, num_workers=workers,
                                  pin_memory=torch.cuda.is_available())

    def __len__(self) -> int:
        return len(self._loader)

    def __iter__(self) -> Iterator[dict]:
        return iter(self._loader)


def _dist_default(rank: int | None, world_size: int | None) -> tuple[int, int]:
    initialised = torch.distributed.is_available() and torch.distributed.is_initialized()
    if rank is None:
        rank = torch.distributed.get_rank() if initialised else 0
    if world_size is None:
        world_size = torch.distributed.get_world_size() if initialised else 1
    if not 0 <= rank < world_size:
        raise ConfigError(f"rank {rank} is outside world size {world_size}")
    return rank, world_size


def make_loader(root: str | Path, split: str, opts: DataOptions | None = None, epoch: int = 0, skip_batches: int = 0,
                *, train: bool | None = None, drop_last: bool | None = None, rank: int | None = None,
                world_size: int | None = None) -> Loader:
    """Batches of ``split`` of the dataset at ``root`` for one epoch, from batch ``skip_batches`` on.

    ``train`` (default: the split is ``train``) shuffles shards and samples with a per-epoch seed and, with
    ``opts.augment``, augments; otherwise the order is the manifest's and nothing is augmented. ``drop_last``
    (default: ``train``) gives only full batches and the same number on every rank; without it the ranks
    together see every sample once and the last batch may be short. ``rank`` and ``world_size`` default to
    torch.distributed's when it is initialised. Each batch is a dict: the views' ``*_rgb`` (B, 3, H, W) and
    ``*_depth`` (B, 1, H, W), ``map`` (B, 3, Hm, Wm), ``angle`` (B,), ``explorable`` (B, 4: src, tgt, ang0,
    ang1) and ``key`` (the sample keys).
    """
    opts = opts or DataOptions()
    root = Path(root)
    if not root.is_dir():
        raise Ego2MapError(f"dataset folder {root} does not exist; pass a folder made by `ego2map data generate`")
    manifest = read_manifest(root)
    splits = manifest["splits"]
    if split not in splits:
        raise Ego2MapError(f"split {split!r} not in {root}; use one of {', '.join(splits)}")
    if skip_batches < 0 or epoch < 0:
        raise ConfigError(f"epoch and skip_batches must be ≥ 0, got {epoch} and {skip_batches}")
    rank, world_size = _dist_default(rank, world_size)
    train = split == "train" if train is None else train
    drop_last = train if drop_last is None else drop_last
    order = list(range(len(splits[split]["shards"])))
    if train:
        random.Random(_seed(opts.seed, epoch, "shards")).shuffle(order)
    urls = [str(root / splits[split]["shards"][i]) for i in order]
    counts = [splits[split]["shard_counts"][i] for i in order]
    workers = max(1, opts.workers)
    roles, n_batches = _plan(urls, counts, opts.batch_size, workers, rank, world_size, drop_last, skip_batches,
                             _seed(opts.seed, epoch, "samples") if train else None)
    dataset = _Batches(roles, opts, epoch, train and opts.augment, max(0, n_batches - skip_batches))
    return Loader(dataset, opts.workers, splits[split]["samples"], n_batches)
