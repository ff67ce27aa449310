"""A fingerprint of shipped evaluations, for refactors of the Python package that must not
change a number (issue 29, docs/architecture.md): every shipped system, a few methods, three
settings × two short episodes, on two workers (the built-in baseline's runs go to worker
processes), and the sha256 of every episode's costs (float repr) per system and over all.

    python benchmarks/fingerprint_py.py [--methods mako_robust,mako_frozen,mako_rls,edmdc_rls]

Run it before and after a change: the last line (``ALL <sha256>``) must be the same.
"""

from __future__ import annotations

import argparse
import hashlib
import warnings

import mako_rs as mk
from mako_rs.evaluation import EvalConfig, evaluate_many


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="mako_robust,mako_frozen,mako_rls,edmdc_rls")
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args()
    warnings.simplefilter("ignore")  # collapse and range warnings of the short episodes
    cfgs = []
    for system in mk.SYSTEMS:
        s = mk.system(system).settings
        settings = [tuple(map(float, s[i])) for i in (0, 4, len(s) - 1)]
        cfgs.append(EvalConfig(system=system, methods=tuple(args.methods.split(",")), settings=settings,
                               episodes=2, steps=args.steps, seed=3, threads=2))
    total = hashlib.sha256()
    for ev in evaluate_many(cfgs, progress=False, threads=2):
        h = hashlib.sha256()
        for method, per in ev["results"].items():
            for si, eps in enumerate(per):
                for e in eps:
                    line = f"{method}|{si}|{e['total_cost']!r}|{[repr(float(c)) for c in e['costs']]}".encode()
                    h.update(line)
                    total.update(line)
        print(ev["config"]["system"], h.hexdigest())
    print("ALL", total.hexdigest())


if __name__ == "__main__":
    main()
