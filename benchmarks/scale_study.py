"""The adaptation law is not invariant to the scale of the lifted state. Rescaling the
lifted coordinates, g' = s·g (last encoder layer ×s, B ×s, C ÷s, A unchanged), gives a model
with exactly the same predictions and the same MPC, yet a different adaptation: the law's
step λ = (2−α)/max(‖[g; ū]‖², ‖g‖²) is a Kaczmarz projection in the Frobenius metric of the
*scaled* operators, which in the original coordinates splits a correction between Â and B̂
in the ratio ‖g‖² : ‖ū‖². A small ‖g‖ (e.g. an encoder shrunk by an L2 penalty) sends the
corrections into the input gain B̂; a large one freezes B̂.

This script writes the rescaled models, checks that their predictions agree, and runs
MAKO-Robust and MAKO-frozen on the 10 settings for s ∈ {0.3, 1, 3}.

    python benchmarks/scale_study.py [--systems grn,reactor_separator] [--episodes 3] [--seeds 0,1,2]
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import mako_rs as mk
import numpy as np
from mako_rs.evaluation import EvalConfig
from safetensors.numpy import load_file, save_file
from study_common import parser, print_table, save_rows, seed_models, seeds_of, summary_rows

SCALES = (0.3, 1.0, 3.0)


def rescaled(path: str, s: float, out: Path) -> str:
    from safetensors import safe_open

    with safe_open(path, "np") as f:
        meta = f.metadata()
    t = load_file(path)
    last = max(int(k.split(".")[1]) for k in t if k.startswith("encoder.") and k.endswith(".weight"))
    t[f"encoder.{last}.weight"] = (t[f"encoder.{last}.weight"] * s).astype(np.float32)
    t[f"encoder.{last}.bias"] = (t[f"encoder.{last}.bias"] * s).astype(np.float32)
    t["operators.B"] = (t["operators.B"] * s).astype(np.float32)
    t["operators.C"] = (t["operators.C"] / s).astype(np.float32)
    dst = out / f"{Path(path).parent.name}_{Path(path).stem}_s{s:g}.safetensors"  # one file per seed
    save_file(t, str(dst), metadata=meta)
    return str(dst)


def main() -> None:
    args = parser(__doc__, "grn,reactor_separator", 3).parse_args()
    seeds = seeds_of(args)
    tmp = Path(tempfile.mkdtemp())
    labelled = []
    for system in args.systems.split(","):
        base = seed_models(system, seeds)
        for s in SCALES:
            paths = [rescaled(p, s, tmp) if s != 1.0 else p for p in base]
            # Same predictions (float32 rounding aside).
            m0, m1 = mk.KoopmanModel.load(base[0]), mk.KoopmanModel.load(paths[0])
            xb, ub = np.zeros(m0.n), np.full((15, m0.m), 0.3)
            d = np.max(np.abs(m0.predict(0, xb, ub) - m1.predict(0, xb, ub)))
            print(f"{system} s={s:g}: max prediction difference {d:.1e}")
            assert d < 1e-5, "the rescaled model must predict the same"
            for method in ("mako_robust", "mako_frozen"):
                labelled.append(({"system": system, "scale": s, "method": method},
                                 EvalConfig(system=system, methods=(method,), episodes=args.episodes,
                                            models={"mako": paths})))
    rows = summary_rows(labelled)
    save_rows(rows, args.out, "scale_study.json")
    print_table(rows, [("system", lambda r: r["system"]), ("scale s of g", lambda r: f"{r['scale']:g}"),
                       ("method", lambda r: r["method"]),
                       ("median cumulative cost", lambda r: f"{r['median_cost']:.4g}"),
                       ("grid settings regulated", lambda r: f"{r['settings_regulated']}/9"),
                       ("collapsed", lambda r: f"{r['collapsed']}/{r['episodes']}")])

if __name__ == "__main__":
    main()
