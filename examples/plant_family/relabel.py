"""A family model file under another plant's name and spec, tensors copied verbatim: ball_beam_pos
is ball_beam with Q = [1, 0, 0, 0] (the same simulator, data and training; only the MPC's weight
differs), so its model for a training seed is ball_beam's, relabelled.

    python examples/plant_family/relabel.py SRC.safetensors DST.safetensors ball_beam_pos '[1, 0, 0, 0]'
"""

from __future__ import annotations

import json
import sys

from mako_rs.tuning import rewrite_metadata


def relabel(src: str, dst: str, name: str, q: list[float]) -> None:
    def update(meta: dict[str, str]) -> None:
        spec = json.loads(meta["spec"])
        spec["name"], spec["q"] = name, q
        meta["system"], meta["spec"] = name, json.dumps(spec)

    rewrite_metadata(src, update, dst)


if __name__ == "__main__":
    if len(sys.argv) != 5:
        raise SystemExit(__doc__)
    relabel(sys.argv[1], sys.argv[2], sys.argv[3], [float(v) for v in json.loads(sys.argv[4])])
