"""The ball and beam of ball_beam.py with the weight on the ball's position only (Q = [1, 0,
0, 0]): what a newcomer writes first. Same plant, data and training tasks; the MPC does not
damp the beam, the plans are bang-bang onto the beam's stops and no method regulates from
rest. This is where adaptation with the default options *hurt* in the 'before' runs
(MAKO-Robust 1.2–6.1× MAKO-frozen from rest, collapses at two settings), so it stays in the
family as the case the tuner and the guard must handle.
"""

from __future__ import annotations

import dataclasses

from ball_beam import (  # noqa: F401  (the module shape of the family)
    NOMINAL,
    REGULATED,
    SETTINGS,
    STEPS,
    TRAIN_RANGE,
    cost,
    done,
    reset,
    reset_near,
    reset_rest,
    steady_state,
    step,
    task_params,
    u_steady,
)
from ball_beam import SPEC as _SPEC

SPEC = dataclasses.replace(_SPEC, name="ball_beam_pos", q=[1.0, 0.0, 0.0, 0.0])
