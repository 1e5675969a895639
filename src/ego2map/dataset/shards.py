"""WebDataset tar shards: the sample schema, encoders and decoders, and byte-reproducible tar writing.

A sample is a group of tar members sharing a key (``<key>.<field>``), in the order of `FIELDS`. Members carry
fixed metadata (mtime 0, owner root, mode 0644) so that the same samples always give the same bytes.
"""

from __future__ import annotations

import io
import json
import os
import tarfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
from PIL import Image

from ego2map.errors import Ego2MapError

VIEWS = ("src", "tgt", "ang0", "ang1")
FIELDS = (*(f"{v}.{kind}" for v in VIEWS for kind in ("rgb.jpg", "depth.png")), "map.labels.png", "meta.json")


def encode_rgb(rgb: np.ndarray, quality: int = 95) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality, subsampling=0)
    return buf.getvalue()


def encode_depth(depth_m: np.ndarray) -> bytes:
    """Depth in metres as a 16-bit PNG of millimetres."""
    mm = np.clip(np.rint(depth_m * 1000.0), 0, 65535).astype(np.uint16)
    buf = io.BytesIO()
    Image.fromarray(mm).save(buf, format="PNG")
    return buf.getvalue()


def encode_labels(labels: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(labels.astype(np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def decode_rgb(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def decode_depth(data: bytes) -> np.ndarray:
    """Metres (float32) from a 16-bit millimetre PNG."""
    return np.asarray(Image.open(io.BytesIO(data)), dtype=np.float32) / 1000.0


def decode_labels(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)), dtype=np.uint8)


def decode_sample(members: dict[str, bytes]) -> dict:
    """Arrays and metadata of one sample's members (field name -> bytes)."""
    out: dict = {"meta": json.loads(members["meta.json"])}
    for v in VIEWS:
        out[f"{v}_rgb"] = decode_rgb(members[f"{v}.rgb.jpg"])
        out[f"{v}_depth"] = decode_depth(members[f"{v}.depth.png"])
    out["map_labels"] = decode_labels(members["map.labels.png"])
    return out


def _tarinfo(name: str, size: int) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = size, 0, 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    return info


def write_tar(path: str | os.PathLike, samples: Iterable[tuple[str, dict[str, bytes]]]) -> int:
    """Write samples (key, {field: bytes}) to a tar at ``path`` atomically; returns how many were written."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    count = 0
    try:
        with open(tmp, "wb") as fh, tarfile.open(fileobj=fh, mode="w", format=tarfile.USTAR_FORMAT) as tar:
            for key, members in samples:
                if "." in key or "/" in key:
                    raise Ego2MapError(f"sample key {key!r} may not contain '.' or '/' (WebDataset splits on them)")
                for name in sorted(members, key=_field_order):
                    data = members[name]
                    tar.addfile(_tarinfo(f"{key}.{name}", len(data)), io.BytesIO(data))
                count += 1
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return count


def _field_order(name: str) -> tuple[int, str]:
    return (FIELDS.index(name) if name in FIELDS else len(FIELDS), name)


def read_tar(path: str | os.PathLike) -> Iterator[tuple[str, dict[str, bytes]]]:
    """Samples of a tar written by `write_tar`, in order, as (key, {field: bytes})."""
    with tarfile.open(path, mode="r") as tar:
        key, members = None, {}
        for info in tar:
            if not info.isfile():
                continue
            k, _, fieldname = info.name.partition(".")
            if k != key and key is not None:
                yield key, members
                members = {}
            key = k
            members[fieldname] = tar.extractfile(info).read()
        if key is not None:
            yield key, members


def index_tar(path: str | os.PathLike) -> list[tuple[str, list[tuple[str, int, int]]]]:
    """Where each sample's members lie in a tar: [(key, [(field, data offset, size), …]), …] in order."""
    out: list[tuple[str, list[tuple[str, int, int]]]] = []
    with tarfile.open(path, mode="r") as tar:
        for info in tar:
            if not info.isfile():
                continue
            key, _, fieldname = info.name.partition(".")
            if not out or out[-1][0] != key:
                out.append((key, []))
            out[-1][1].append((fieldname, info.offset_data, info.size))
    return out


def read_members(path: str | os.PathLike, members: list[tuple[str, int, int]]) -> dict[str, bytes]:
    """One sample's members, read from their offsets in the tar at ``path`` (see `index_tar`)."""
    with open(path, "rb") as fh:
        out = {}
        for fieldname, offset, size in members:
            fh.seek(offset)
            out[fieldname] = fh.read(size)
        return out
