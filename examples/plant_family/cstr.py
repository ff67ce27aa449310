"""An exothermic continuous stirred-tank reactor (CSTR), first-order A → B (n = 2, m = 1).

State (C_A, T): the reactant's concentration and the reactor temperature. The coolant
temperature T_c ∈ [250, 350] K of the jacket is the input. θ = (E/R, UA), the activation
temperature of the Arrhenius rate k(T) = k0·exp(−(E/R)/T) and the jacket's heat-transfer
coefficient, are the uncertain parameters: E/R sets the rate at the operating point
(± 100 K moves it by a factor 1.33) and how steeply it rises with T, UA how strongly the
coolant acts. The regulated temperature T_REF = 390 K lies on the upper (ignited) branch
at 93 % conversion: stable at every setting but lightly damped (complex poles; the least
damped, −0.9 ± 4.8i /min, at the slow, strongly cooled outside setting, which would
already oscillate at 385 K), held with

    T_c,ss = T_REF − (q/V·(T_f − T_REF) + β·k(T_REF)·C_A,ss)·V·ρ·c_p/UA

between 281 K and 340 K over the settings. Around T_c ≈ 297–305 K the nominal reactor has
three steady states (the middle one unstable); below it extinguishes, above it runs away
to the upper branch. The textbook reactor of Seborg et al. (Process Dynamics and Control),
time in min:

    dC_A/dt = q/V·(C_Af − C_A) − k(T)·C_A
    dT/dt   = q/V·(T_f − T) + β·k(T)·C_A + UA/(V·ρ·c_p)·(T_c − T),   β = −ΔH/(ρ·c_p)

integrated with RK4 substeps (more in a runaway; C_A clipped at 0), plus a small Gaussian
process noise. The start from rest is a cold start: the reactor full of feed at 300 K,
90 K below the set point — the coolant saturates hot at first to ignite the reaction,
then must cool hard before the reactant's heat (an adiabatic rise of 209 K) overshoots.
"""

from __future__ import annotations

import mako_rs as mk
import numpy as np
from common import advance, near, uniform_tasks

DT = 0.05  # min per control step
SUBSTEPS = 10
MAX_SUBSTEPS = 4000  # a runaway's stiff rate (see step)
STEPS = 200  # per evaluation episode (10 min)
FLOW_V = 1.0  # q/V, 1/min (q = 100 L/min, V = 100 L)
CA_FEED = 1.0  # mol/L
T_FEED = 350.0  # K
K0 = 7.2e10  # 1/min
RHO_CP = 1000.0 * 0.239  # J/(L·K)
BETA = 5.0e4 / RHO_CP  # K·L/mol, −ΔH/(ρ·c_p) with −ΔH = 5·10⁴ J/mol
VOLUME = 100.0  # L
T_REF = 390.0  # K, on the upper (ignited) branch
U_BOX = (250.0, 350.0)  # K, coolant temperature
NOISE = (1e-3, 0.05)
NOMINAL = (8750.0, 5.0e4)  # (E/R K, UA J/(min·K))
TRAIN_RANGE = ((8650.0, 8850.0), (4.0e4, 6.0e4))
# outside: a fast reaction under weak cooling (T_c,ss = 281 K) and a slow one under strong cooling (340 K)
SETTINGS = [NOMINAL, (8680.0, 4.4e4), (8820.0, 5.6e4), (8550.0, 3.5e4), (8950.0, 7.0e4)]
REGULATED = 1.0  # tail stage cost below which an episode counts as regulated (|T − 390| < 1 K)


def _rate(t: float, th: np.ndarray) -> float:
    return float(K0 * np.exp(-th[0] / t))


def steady_state(theta: np.ndarray) -> np.ndarray:
    """(C_A, T) at the set point: the reactant balance at T_REF fixes C_A."""
    k = _rate(T_REF, np.asarray(theta, dtype=float))
    return np.array([FLOW_V * CA_FEED / (FLOW_V + k), T_REF])


def u_steady(theta: np.ndarray) -> float:
    """The coolant temperature that holds T_REF: the jacket removes the heat of reaction
    and the feed's."""
    th = np.asarray(theta, dtype=float)
    ca = steady_state(th)[0]
    heat = FLOW_V * (T_FEED - T_REF) + BETA * _rate(T_REF, th) * ca  # K/min
    return float(T_REF - heat * VOLUME * RHO_CP / th[1])


SPEC = mk.SystemSpec(
    name="cstr",
    state_dim=2,
    input_dim=1,
    u_low=U_BOX[0],
    u_high=U_BOX[1],
    x_ref=list(steady_state(np.asarray(NOMINAL))),  # C_A carries no weight
    q=[0.0, 1.0],  # regulate the temperature
    r=0.01,
    state_names=["C_A", "T"],
    input_names=["T_c"],
    param_names=["E_R", "UA"],
)


def _rhs(z: np.ndarray, u: float, th: np.ndarray) -> np.ndarray:
    ca, t = max(z[0], 0.0), z[1]
    r = _rate(t, th) * ca
    return np.array([FLOW_V * (CA_FEED - ca) - r,
                     FLOW_V * (T_FEED - t) + BETA * r + th[1] / (VOLUME * RHO_CP) * (u - t)])


def step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One control step (DT minutes) under coolant temperature u at θ = (E/R, UA). A
    runaway (the adiabatic rise β·C_AF is 209 K) makes the rate stiff: the step is redone
    with more substeps until k·h ≤ 0.5 at its start and end."""
    th = np.asarray(theta, dtype=float)
    substeps = SUBSTEPS
    while True:
        z = advance(_rhs, x, u, th, rng, dt=DT, substeps=substeps, u_box=U_BOX, noise=(0.0, 0.0))
        k_max = max(_rate(float(x[1]), th), _rate(float(z[1]), th)) if np.all(np.isfinite(z)) else np.inf
        if k_max * DT / substeps <= 0.5 or substeps >= MAX_SUBSTEPS:
            break
        substeps = int(min(MAX_SUBSTEPS, max(2 * substeps, np.ceil(2.0 * k_max * DT))))
    z = z + np.asarray(NOISE) * rng.standard_normal(2)
    z[0] = max(z[0], 0.0)
    return z


def reset(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Data collection: C_A uniform in [0, 1] mol/L, T in [300, 400] K."""
    return np.array([rng.uniform(0.0, CA_FEED), rng.uniform(300.0, 400.0)])


def reset_rest(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Cold start: the reactor full of feed (C_A = 1 mol/L) at 300 K (± 1 K)."""
    return np.array([CA_FEED, near(rng, [300.0], [1.0])[0]])


def reset_near(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Around the set point: C_A ± 0.02 mol/L, T ± 2 K (std)."""
    return np.maximum(near(rng, steady_state(theta), [0.02, 2.0]), 0.0)


def cost(x: np.ndarray, u: np.ndarray) -> float:
    """Stage cost: squared temperature error (K²)."""
    return float((x[1] - T_REF) ** 2)


def task_params(num_tasks: int, seed: int) -> np.ndarray:
    return uniform_tasks(TRAIN_RANGE, num_tasks, seed)
