"""Failed frames saved for diagnosis: `<time>_<n>_e<code>.png` and a `.json` beside it with
the reason and detections. Disk use is bounded: the oldest files go first."""

from __future__ import annotations

import json
import logging
import os
import time

import numpy as np

from photopose.imageio import write_image
from photopose.io import atomic_write

log = logging.getLogger("photopose.daemon")


def detections_json(det) -> list[dict] | None:
    if det is None:
        return None
    ids = np.asarray(det.ids)
    xy = np.asarray(det.xy)
    return [{"id": None if ids[i] < 0 else int(ids[i]), "x": float(xy[i, 0]), "y": float(xy[i, 1])} for i in range(len(ids))]


class Diagnostics:
    def __init__(self, directory: str, max_bytes: int):
        self.dir, self.max_bytes = directory, max_bytes
        os.makedirs(directory, exist_ok=True)
        self.n = 0

    def save(self, image: np.ndarray, outcome, info: dict) -> None:
        """Runs on a worker thread; a failure here is logged, never raised into the loop."""
        try:
            self.n += 1
            stem = os.path.join(self.dir, f"{time.strftime('%Y%m%dT%H%M%S')}_{os.getpid()}_{self.n:06d}_e{int(outcome.error)}")
            write_image(stem + ".png", image)
            data = {"error": int(outcome.error), "reason": outcome.reason, **info,
                    "detections": detections_json(outcome.detections)}
            with atomic_write(stem + ".json") as f:
                json.dump(data, f, indent=1)
            self.prune()
        except Exception as e:
            log.warning("cannot save diagnostics in %s: %s", self.dir, e)

    def prune(self) -> None:
        files = []
        for name in os.listdir(self.dir):
            p = os.path.join(self.dir, name)
            if name.endswith((".png", ".json")) and os.path.isfile(p):
                st = os.stat(p)
                files.append((st.st_mtime_ns, name, st.st_size, p))
        files.sort()
        total = sum(f[2] for f in files)
        for _, _, size, p in files:
            if total <= self.max_bytes:
                break
            os.unlink(p)
            total -= size
