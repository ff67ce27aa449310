"""A family model file under another plant's name and spec, tensors copied verbatim: ball_beam_pos
is ball_beam with Q = [1, 0, 0, 0] (the same simulator, data and training; only the MPC's weight
differs), so its model for a training seed is ball_beam's, relabelled.

    python examples/plant_family/relabel.py SRC.safetensors DST.safetensors ball_beam_pos '[1, 0, 0, 0]'
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path


def relabel(src: str, dst: str, name: str, q: list[float]) -> None:
    data = Path(src).read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    meta = header["__metadata__"]
    meta["system"] = name
    spec = json.loads(meta["spec"])
    spec["name"], spec["q"] = name, q
    meta["spec"] = json.dumps(spec)
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)  # keep the tensor data 8-byte aligned
    Path(dst).write_bytes(struct.pack("<Q", len(text)) + text + data[8 + n:])


if __name__ == "__main__":
    if len(sys.argv) != 5:
        raise SystemExit(__doc__)
    relabel(sys.argv[1], sys.argv[2], sys.argv[3], [float(v) for v in json.loads(sys.argv[4])])
