"""A minimal Adam (OG-UPCR's GRPA, the gsfilter MLP, ``regbench train``), the update of
``torch.optim.Adam`` (default betas and ε; ``weight_decay`` as torch's L2 term added to the gradient).

Why not ``torch.optim.Adam``: in torch 2.13 the first optimiser constructed in a process imports
``torch._dynamo`` (its ``__init__`` is wrapped by ``torch._disable_dynamo``), 2–5 s of one core that every
fresh regbench worker running og-upcr or gsfilter paid on its first pair, and every ``regbench train``.
The arithmetic below is PyTorch's single-tensor path, in its order of operations, so the iterates agree
to rounding (tests/methods/test_gs_raster.py checks it against ``torch.optim.Adam``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch


class Adam:
    """Adam over parameter groups ``[(tensors, lr), …]``; β = (0.9, 0.999), ε = 1e-8.

    ``weight_decay`` λ adds λ·p to each gradient before the moments (``torch.optim.Adam``'s L2 penalty,
    not AdamW's decoupled decay)."""

    def __init__(
        self,
        groups: Sequence[tuple[Sequence[torch.Tensor], float]],
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
    ) -> None:
        self.groups = [(list(params), float(lr)) for params, lr in groups]
        self.beta1, self.beta2 = betas
        self.eps = eps
        self.weight_decay = float(weight_decay)
        self.steps = 0
        self._m = {id(p): torch.zeros_like(p) for params, _ in self.groups for p in params}
        self._v = {id(p): torch.zeros_like(p) for params, _ in self.groups for p in params}

    def zero_grad(self) -> None:
        for params, _ in self.groups:
            for p in params:
                p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One update of every parameter that has a gradient."""
        self.steps += 1
        correction1 = 1 - self.beta1**self.steps
        correction2_sqrt = (1 - self.beta2**self.steps) ** 0.5
        for params, lr in self.groups:
            for p in params:
                if p.grad is None:
                    continue
                grad = p.grad if not self.weight_decay else p.grad.add(p, alpha=self.weight_decay)
                m, v = self._m[id(p)], self._v[id(p)]
                m.lerp_(grad, 1 - self.beta1)
                v.mul_(self.beta2).addcmul_(grad, grad, value=1 - self.beta2)
                denom = (v.sqrt() / correction2_sqrt).add_(self.eps)
                p.addcdiv_(m, denom, value=-lr / correction1)

    def state_dict(self) -> dict[str, object]:
        """The step count and both moments (in parameter order, on the CPU): what a resumed training
        needs for the steps an uninterrupted one takes. The learning rates are not state (a resumed
        session may change them)."""
        params = [p for group, _ in self.groups for p in group]
        return {
            "steps": self.steps,
            "m": [self._m[id(p)].detach().cpu().clone() for p in params],
            "v": [self._v[id(p)].detach().cpu().clone() for p in params],
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict`'s values into the moments of the same parameters (same order and
        shapes); ValueError when they do not match."""
        params = [p for group, _ in self.groups for p in group]
        m, v = state["m"], state["v"]
        if not (isinstance(m, list) and isinstance(v, list) and len(m) == len(v) == len(params)):
            raise ValueError(f"Adam state: expected the moments of {len(params)} tensors")
        for p, mk, vk in zip(params, m, v, strict=True):
            if mk.shape != p.shape or vk.shape != p.shape:
                shapes = f"{tuple(mk.shape)} for a parameter of shape {tuple(p.shape)}"
                raise ValueError(f"Adam state: moments of shape {shapes}")
            self._m[id(p)].copy_(mk)
            self._v[id(p)].copy_(vk)
        self.steps = int(state["steps"])  # type: ignore[call-overload]
