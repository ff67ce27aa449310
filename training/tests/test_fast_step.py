"""The fast training step (model.loss(fast=True), the default) against the reference path.

Same loss and the same gradient of every parameter, within float rounding, on small seeded
random models and batches, in float32 and float64, with and without the latent-consistency
term and the encoder L2; plus a gradcheck of the rollout's hand-written backward.
"""

from __future__ import annotations

from pathlib import Path

import mako_train as mt
import pytest
import torch
from mako_train.config import DeskoConfig, MakoConfig
from mako_train.data import Batch, MakoDataset
from mako_train.model import DeskoModel, LinearRollout, MakoModel

N_TASKS, N, M, H_WIN, B = 3, 4, 2, 16, 5
TOL = {torch.float32: {"rtol": 1e-5, "atol": 1e-7}, torch.float64: {"rtol": 1e-10, "atol": 1e-13}}


def _batch(dtype: torch.dtype, all_tasks: bool, seed: int) -> Batch:
    gen = torch.Generator().manual_seed(seed)
    task = torch.arange(N_TASKS) if all_tasks else torch.tensor([2, 0, 2, 1])
    G = task.numel()
    x = torch.randn(G, B, H_WIN, N, generator=gen, dtype=dtype)
    u = torch.randn(G, B, H_WIN - 1, M, generator=gen, dtype=dtype)
    return Batch(x=x, u=u, task=task, all_tasks=all_tasks)


def _mako(dtype: torch.dtype, w_g: float, l2: float, seed: int) -> MakoModel:
    torch.manual_seed(seed)
    # per-task operators that differ (shared_init=False) and a non-trivial A, so a mixed-up
    # task or step index in the backward shows
    cfg = MakoConfig(hidden=(16, 16), h=8, w_g=w_g, l2=l2, a_init_noise=0.3, shared_init=False)
    return MakoModel(N, M, N_TASKS, cfg).to(dtype)


def _loss_and_grads(
    model: torch.nn.Module, batch: Batch, fast: bool, seed: int = 0
) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    model.zero_grad(set_to_none=True)
    torch.manual_seed(seed)  # DeSKO's reparameterized sample
    loss, parts = model.loss(batch, fast=fast)
    loss.backward()
    grads = {name: p.grad.clone() for name, p in model.named_parameters() if p.grad is not None}
    return loss.detach(), parts, grads


def _assert_same(ref: tuple, new: tuple, dtype: torch.dtype) -> None:
    (l_ref, p_ref, g_ref), (l_new, p_new, g_new) = ref, new
    tol = TOL[dtype]
    torch.testing.assert_close(l_new, l_ref, **tol)
    assert p_new.keys() == p_ref.keys()
    for k in p_ref:
        torch.testing.assert_close(p_new[k], p_ref[k], **tol, msg=f"part {k}")
    assert g_new.keys() == g_ref.keys()
    for name, g in g_ref.items():
        assert g.abs().max() > 0 or name.endswith("bias"), f"{name}: zero reference gradient"
        scale = g.abs().max().item()
        diff = (g_new[name] - g).abs().max().item()
        assert diff <= tol["atol"] + tol["rtol"] * scale, (
            f"{name}: max |grad diff| {diff:.3e} vs max |grad| {scale:.3e} ({dtype})"
        )


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("w_g", [1.0, 0.0])
@pytest.mark.parametrize("l2", [1e-3, 0.0])
@pytest.mark.parametrize("all_tasks", [True, False])
def test_mako_fast_loss_and_gradients_match_reference(
    dtype: torch.dtype, w_g: float, l2: float, all_tasks: bool
) -> None:
    model = _mako(dtype, w_g, l2, seed=1)
    batch = _batch(dtype, all_tasks, seed=2)
    ref = _loss_and_grads(model, batch, fast=False)
    new = _loss_and_grads(model, batch, fast=True)
    assert set(ref[2]) == {name for name, _ in model.named_parameters()}
    _assert_same(ref, new, dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_desko_fast_loss_and_gradients_match_reference(dtype: torch.dtype) -> None:
    torch.manual_seed(3)
    model = DeskoModel(N, M, N_TASKS, DeskoConfig(hidden=(16,), h=6)).to(dtype)
    model.train()
    batch = _batch(dtype, True, seed=4)
    ref = _loss_and_grads(model, batch, fast=False, seed=5)
    new = _loss_and_grads(model, batch, fast=True, seed=5)
    _assert_same(ref, new, dtype)


@pytest.mark.slow
def test_linear_rollout_backward_passes_gradcheck() -> None:
    gen = torch.Generator().manual_seed(6)
    G, b, T, h = 2, 3, 5, 4
    g0 = torch.randn(G, b, h, generator=gen, dtype=torch.float64, requires_grad=True)
    bu = torch.randn(G, b, T, h, generator=gen, dtype=torch.float64, requires_grad=True)
    A = (0.5 * torch.randn(G, h, h, generator=gen, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(LinearRollout.apply, (g0, bu, A))


def test_a_broken_fast_backward_is_caught_and_is_the_default() -> None:
    """The comparison can fail: a fast backward that forms A's gradient from the first step
    only is caught; and ``loss(batch)`` without ``fast`` goes through that backward."""
    model = _mako(torch.float64, 1.0, 0.0, seed=7)
    batch = _batch(torch.float64, True, seed=8)
    ref = _loss_and_grads(model, batch, fast=False)
    orig = LinearRollout.backward

    def broken(ctx, dout):  # type: ignore[no-untyped-def]
        d_g0, d_bu, _ = orig(ctx, dout)
        g0 = ctx.saved_tensors[0]
        return d_g0, d_bu, torch.bmm(d_bu[:, :, 0].transpose(1, 2), g0)

    LinearRollout.backward = staticmethod(broken)  # type: ignore[method-assign]
    try:
        new = _loss_and_grads(model, batch, fast=True)
        model.zero_grad(set_to_none=True)
        model.loss(batch)[0].backward()
        default_a = model.A.grad.clone()
    finally:
        LinearRollout.backward = staticmethod(orig)  # type: ignore[method-assign]
    with pytest.raises(AssertionError, match="A:"):
        _assert_same(ref, new, torch.float64)
    torch.testing.assert_close(default_a, new[2]["A"], rtol=0, atol=0)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["mako", "desko"])
def test_training_fast_matches_reference_training(linear_npz: Path, kind: str) -> None:
    """A whole tiny run: the fast step (fast loss, fused Adam) and the reference step give
    the same trained weights up to float rounding (grown over 100 Adam steps)."""
    ds = MakoDataset.load(linear_npz)
    cfg = mt.override(mt.preset("cartpole", "tiny", kind=kind), {"system": ds.system})
    runs = [mt.train(cfg, ds, fast=fast) for fast in (False, True)]
    ref, new = (r.final_state for r in runs)
    for k, v in ref.items():
        scale = v.abs().max().item()
        diff = (new[k] - v).abs().max().item()
        assert diff <= 1e-4 * max(scale, 1e-3), f"{k}: {diff:.2e} vs {scale:.2e}"
    h_ref, h_new = (r.history["val_pred"] for r in runs)
    assert h_new == pytest.approx(h_ref, rel=1e-4)
