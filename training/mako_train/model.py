"""MAKO model and the DeSKO-style baseline (SPEC §3, §6), in normalized coordinates.

Rollout on a window of task i (column-vector convention, as in docs/model_format.md):
    g_0 = ψ(x̄_0);  g_{t+1} = A_i g_t + B_i ū_t;  x̂_{t+1} = C_i g_{t+1},  t = 0..H-2.

MAKO loss = mean (x̄_t − x̂_t)² over t = 1..H-1            (prediction error, SPEC §7)
          + w_g · mean (sg[ψ(x̄_t)] − g_t)² over t = 1..H-1  (latent consistency)
          + l2 · ½ Σ w² over the encoder weight matrices   (biases not penalized)
          (+ l2_operators · ½ Σ over A, B, C, off by default).

DeSKO-style: μ(x̄) and log σ(x̄) encoders (log σ clamped to [−20, 2]), one shared A, B, C.
Training rolls out from a reparameterized sample g_0 = μ + σ·ε (``sample_train``; the
prediction error that is logged and the model that is exported use g_0 = μ).
Loss = mse_weight · MSE − α · H[q(g_0|x̄_0)], with H the Gaussian entropy summed over the
h dimensions and averaged over the batch; α = exp(log α) is tuned SAC-style by minimizing
log α · (H − H_target) with its own Adam optimizer, so α grows when the entropy falls
below the target (−80) and shrinks when it is above.

Fast training step (``loss(batch, fast=True)``, the default; ``fast=False`` is the
reference path, kept for tests and benchmarks/bench_training.py). Same loss and gradients
up to float rounding, two changes in how they are computed:

* only ψ(x̄_0) of each window carries gradient (ψ(x̄_t), t ≥ 1, enters the loss only as the
  detached target sg[ψ(x̄_t)]), so the encoder runs with autograd on the first states alone
  and on the others under ``torch.no_grad`` (and not at all when w_g = 0), instead of a
  backward pass over all G·b·H encoded states with zero gradient on 15 of every 16;
* the latent recursion g_{t+1} = A g_t + (Bu)_t is one autograd node
  (:class:`LinearRollout`): its backward runs the adjoint recursion
  λ_t = ∂L/∂g_t + Aᵀ λ_{t+1} and then forms ∂L/∂A = Σ_t λ_{t+1} g_tᵀ as one batched matmul
  over all steps and windows, instead of one small matmul per step.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import DeskoConfig, MakoConfig
from .data import Batch


def mlp(widths: list[int]) -> nn.Sequential:
    """Linear layers d_0 → … → d_L with ReLU after all but the last."""
    layers: list[nn.Module] = []
    for i in range(len(widths) - 1):
        layers.append(nn.Linear(widths[i], widths[i + 1]))
        if i < len(widths) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def linears(seq: nn.Sequential) -> list[nn.Linear]:
    return [mod for mod in seq if isinstance(mod, nn.Linear)]


def _rollout_loop(g0: torch.Tensor, Bu: torch.Tensor, A: torch.Tensor) -> torch.Tensor:
    """g_{t+1} = A g_t + (Bu)_t for t = 0..T−1, stacked (G, b, T, h): the reference recursion
    (one ``baddbmm`` per step), also the forward of :class:`LinearRollout`."""
    At = A.transpose(1, 2)
    g = g0
    gs = []
    for t in range(Bu.shape[2]):
        g = torch.baddbmm(Bu[:, :, t], g, At)
        gs.append(g)
    return torch.stack(gs, dim=2)


class LinearRollout(torch.autograd.Function):
    """g_1..g_T (G,b,T,h) of g_{t+1} = A g_t + Bu_t, row form g_{t+1} = g_t Aᵀ + Bu_t.

    Inputs g0 (G,b,h), Bu (G,b,T,h), A (G,h,h). The forward is the reference loop
    (``baddbmm`` per step, bit-identical values); the backward is the adjoint recursion with
    the gradient of A formed once, ∂L/∂A = Σ_{b,t} λ_{t+1} g_tᵀ, as a single bmm over b·T.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx, g0: torch.Tensor, Bu: torch.Tensor, A: torch.Tensor
    ) -> torch.Tensor:
        out = _rollout_loop(g0, Bu, A)
        ctx.save_for_backward(g0, out, A)
        return out

    @staticmethod
    def backward(ctx, dout: torch.Tensor):  # type: ignore[override]
        g0, out, A = ctx.saved_tensors
        T = out.shape[2]
        # lam[:, :, s] = total gradient of g_{s+1}: lam_s = dout_s + lam_{s+1} A (row form)
        lams: list[torch.Tensor] = [dout[:, :, T - 1]]
        for s in range(T - 2, -1, -1):
            lams.append(torch.baddbmm(dout[:, :, s], lams[-1], A))
        lams.reverse()
        lam = torch.stack(lams, dim=2)  # (G,b,T,h)
        d_g0 = torch.bmm(lam[:, :, 0], A) if ctx.needs_input_grad[0] else None
        d_bu = lam if ctx.needs_input_grad[1] else None
        d_a = None
        if ctx.needs_input_grad[2]:
            G, b, _, h = out.shape
            prev = torch.cat([g0.unsqueeze(2), out[:, :, : T - 1]], dim=2)  # g_0..g_{T-1}
            d_a = torch.bmm(lam.reshape(G, b * T, h).transpose(1, 2), prev.reshape(G, b * T, h))
        return d_g0, d_bu, d_a


def _init_operators(
    num_tasks: int,
    n: int,
    m: int,
    h: int,
    a_scale: float,
    a_noise: float,
    bc_std: float,
    shared: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    k = 1 if shared else num_tasks
    A = a_scale * torch.eye(h).expand(k, h, h) + a_noise / math.sqrt(h) * torch.randn(k, h, h)
    B = bc_std / math.sqrt(h) * torch.randn(k, h, m)
    C = bc_std / math.sqrt(h) * torch.randn(k, n, h)
    if shared:
        A, B, C = (t.expand(num_tasks, *t.shape[1:]) for t in (A, B, C))
    return A.clone(), B.clone(), C.clone()


class KoopmanBase(nn.Module):
    """Encoder plus per-task operators A (N,h,h), B (N,h,m), C (N,n,h)."""

    kind = "base"
    encoder: nn.Sequential

    def __init__(self, n: int, m: int, h: int, num_tasks: int) -> None:
        super().__init__()
        self.n, self.m, self.h, self.num_tasks = n, m, h, num_tasks
        self.A = nn.Parameter(torch.zeros(num_tasks, h, h))
        self.B = nn.Parameter(torch.zeros(num_tasks, h, m))
        self.C = nn.Parameter(torch.zeros(num_tasks, n, h))

    def encoder_widths(self) -> list[int]:
        lin = linears(self.encoder)
        return [lin[0].in_features] + [layer.out_features for layer in lin]

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder(x)

    def _operators(
        self, task: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if task is None:  # one group per task, in task order: no gather needed
            return self.A, self.B, self.C
        return self.A[task], self.B[task], self.C[task]

    def rollout(
        self,
        g0: torch.Tensor,
        u: torch.Tensor,
        task: torch.Tensor | None,
        fast: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """g0 (G,b,h), u (G,b,T,m), task (G,) → g_1..g_T (G,b,T,h), x̂_1..x̂_T (G,b,T,n).

        ``task=None`` means G = N groups in task order (the training batches).
        ``fast``: the recursion as one :class:`LinearRollout` node (same values, a cheaper
        backward); ``False`` is the reference per-step autograd graph.
        """
        A, B, C = self._operators(task)
        Bu = torch.einsum("gbtm,ghm->gbth", u, B)
        if fast:
            G = LinearRollout.apply(g0, Bu, A)
        else:
            G = _rollout_loop(g0, Bu, A)
        xhat = torch.einsum("gbth,gnh->gbtn", G, C)
        return G, xhat

    @torch.no_grad()
    def prediction_sse(self, batch: Batch) -> tuple[float, int]:
        """Sum of squared prediction errors over t = 1..H-1 (deterministic encoding), count."""
        g0 = self.encode(batch.x[:, :, 0])
        _, xhat = self.rollout(g0, batch.u, batch.rollout_task)
        err = (batch.x[:, :, 1:] - xhat).square()
        return float(err.sum(dtype=torch.float64)), err.numel()


class MakoModel(KoopmanBase):
    kind = "mako"

    def __init__(self, n: int, m: int, num_tasks: int, cfg: MakoConfig) -> None:
        super().__init__(n, m, cfg.h, num_tasks)
        self.cfg = cfg
        self.encoder = mlp([n, *cfg.hidden, cfg.h])
        A, B, C = _init_operators(
            num_tasks,
            n,
            m,
            cfg.h,
            cfg.a_init_scale,
            cfg.a_init_noise,
            cfg.bc_init_std,
            cfg.shared_init,
        )
        with torch.no_grad():
            self.A.copy_(A)
            self.B.copy_(B)
            self.C.copy_(C)

    def loss(
        self, batch: Batch, fast: bool = True
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Training loss and its parts; ``fast=False`` is the reference computation."""
        if fast:
            g0 = self.encode(batch.x[:, :, 0])  # the only encoded states that carry gradient
            target = None
            if self.cfg.w_g:
                with torch.no_grad():
                    target = self.encode(batch.x[:, :, 1:])  # sg[ψ(x̄_t)], t = 1..H-1
        else:
            psi = self.encode(batch.x)  # (G,b,H,h): ψ of every state, encoded once
            g0, target = psi[:, :, 0], psi[:, :, 1:].detach()
        g, xhat = self.rollout(g0, batch.u, batch.rollout_task, fast=fast)
        pred = (batch.x[:, :, 1:] - xhat).square().mean()
        total = pred
        parts = {"pred": pred.detach()}
        if self.cfg.w_g:
            assert target is not None
            latent = (target - g).square().mean()
            total = total + self.cfg.w_g * latent
            parts["latent"] = latent.detach()
        if self.cfg.l2:
            l2 = 0.5 * sum(layer.weight.square().sum() for layer in linears(self.encoder))
            total = total + self.cfg.l2 * l2
            parts["l2"] = l2.detach()
        if self.cfg.l2_operators:
            l2o = 0.5 * (self.A.square().sum() + self.B.square().sum() + self.C.square().sum())
            total = total + self.cfg.l2_operators * l2o
        parts["loss"] = total.detach()
        return total, parts


class DeskoModel(KoopmanBase):
    """DeSKO-style stochastic Koopman model; ``encoder`` is the mean encoder μ."""

    kind = "desko"

    def __init__(self, n: int, m: int, num_tasks: int, cfg: DeskoConfig) -> None:
        super().__init__(n, m, cfg.h, num_tasks)
        self.cfg = cfg
        self.encoder = mlp([n, *cfg.hidden, cfg.h])
        self.logsigma_encoder = mlp([n, *cfg.hidden, cfg.h])
        self.log_alpha = nn.Parameter(torch.tensor(float(cfg.init_log_alpha)))
        A, B, C = _init_operators(
            num_tasks, n, m, cfg.h, cfg.a_init_scale, cfg.a_init_noise, cfg.bc_init_std, True
        )
        with torch.no_grad():
            self.A.copy_(A)
            self.B.copy_(B)
            self.C.copy_(C)

    def model_parameters(self) -> list[nn.Parameter]:
        return [p for name, p in self.named_parameters() if name != "log_alpha"]

    def log_sigma(self, x: torch.Tensor) -> torch.Tensor:
        return self.logsigma_encoder(x).clamp(self.cfg.log_sigma_min, self.cfg.log_sigma_max)

    def loss(
        self, batch: Batch, fast: bool = True
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Training loss and its parts; ``fast`` selects the rollout (see the module doc)."""
        x0 = batch.x[:, :, 0]
        mu = self.encode(x0)
        log_sigma = self.log_sigma(x0)
        if self.cfg.sample_train and self.training:
            g0 = mu + log_sigma.exp() * torch.randn_like(mu)
        else:
            g0 = mu
        _, xhat = self.rollout(g0, batch.u, batch.rollout_task, fast=fast)
        mse = (batch.x[:, :, 1:] - xhat).square().mean()
        entropy = (log_sigma + 0.5 * math.log(2 * math.pi * math.e)).sum(-1).mean()
        alpha = self.log_alpha.exp().detach()
        model_loss = self.cfg.mse_weight * mse - alpha * entropy
        alpha_loss = self.log_alpha * (entropy.detach() - self.cfg.entropy_target)
        parts = {
            "loss": model_loss.detach(),
            "pred": mse.detach(),
            "entropy": entropy.detach(),
            "alpha": alpha,
        }
        return model_loss + alpha_loss, parts


def build_model(
    kind: str, n: int, m: int, num_tasks: int, mako: MakoConfig, desko: DeskoConfig
) -> KoopmanBase:
    if kind == "mako":
        return MakoModel(n, m, num_tasks, mako)
    if kind == "desko":
        return DeskoModel(n, m, num_tasks, desko)
    raise ValueError(f"unknown model kind {kind!r}")
