"""COLMAP dense-map files (``stereo/depth_maps/*.bin``, ``stereo/normal_maps/*.bin``) and ``fusion.cfg``.

Format (FINDINGS.md, checked against pycolmap 4.2 fusion): an ASCII header ``W&H&C&`` then
little-endian float32, channel planar (C, H, W). Depth is camera-frame z at integer pixel
indices; normals are unit vectors in the camera frame. We write the files ourselves because
``pycolmap.NormalMap.from_array`` copies (H, W, 3) straight into the planar buffer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.atomic import atomic_path, write_text_atomic


def write_map(path: Path, array: np.ndarray) -> Path:
    """Write an (H, W) or (H, W, C) float map atomically in COLMAP's format; return ``path``."""
    planar = np.asarray(array, dtype="<f4")
    planar = planar[None] if planar.ndim == 2 else planar.transpose(2, 0, 1)
    channels, height, width = planar.shape
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        handle.write(f"{width}&{height}&{channels}&".encode("ascii"))
        handle.write(np.ascontiguousarray(planar).tobytes())
    return Path(path)


def read_map(path: Path) -> np.ndarray:
    """Read a COLMAP dense map: (H, W) for one channel, else (H, W, C)."""
    data = Path(path).read_bytes()
    fields, offset = [], 0
    for _ in range(3):
        end = data.index(b"&", offset)
        fields.append(int(data[offset:end]))
        offset = end + 1
    width, height, channels = fields
    planar = np.frombuffer(data, dtype="<f4", count=width * height * channels, offset=offset)
    planar = planar.reshape(channels, height, width)
    return planar[0].copy() if channels == 1 else planar.transpose(1, 2, 0).copy()


def write_fusion_cfg(stereo_dir: Path, image_names: list[str]) -> Path:
    """List the images whose maps fusion reads (it reads exactly these names)."""
    return write_text_atomic(Path(stereo_dir) / "fusion.cfg", "".join(f"{name}\n" for name in image_names))
