"""The gold objects of a state as numpy arrays (what ``info["objects"]`` holds)."""

from __future__ import annotations

import numpy as np


def objects_dict(raw: tuple[bytes, bytes, bytes]) -> dict[str, np.ndarray]:
    """``type`` (k,) int64 type ids (names: the env's ``type_names``), ``center`` (k, 2) float32
    ``[x, y]`` and ``bbox`` (k, 4) float32 ``[x0, y0, x1, y1]`` in pixels (``x1``, ``y1``
    exclusive), in draw order."""
    types, centres, boxes = raw
    return {
        "type": np.frombuffer(types, np.uint8).astype(np.int64),
        "center": np.frombuffer(centres, "<f4").reshape(-1, 2).copy(),
        "bbox": np.frombuffer(boxes, "<f4").reshape(-1, 4).copy(),
    }
