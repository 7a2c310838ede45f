"""SB3's twin ``ContinuousCritic`` Q networks as one stacked network, with hand-written passes.

Their weights (and those of the target critics) are rebound as views into one flat tensor per network, so
the twin forward is one ``baddbmm`` per layer without stacking, the gradients of both land in one ``bmm``
per layer, and Polyak averaging of all critic weights is one ``lerp_``.  The same ``Parameter`` objects
stay in place, so SB3's optimizer, ``state_dict`` and save/load are untouched.
"""

from __future__ import annotations

import torch as th

from sb3_photonic_snn.fast.layers import relu_backward

Tensor = th.Tensor


class TwinCritic:
    """The ``n`` Q networks of a critic and its target as stacked networks on flat storage.

    ``layers``/``target_layers`` come from :func:`sb3_photonic_snn.fast.twin_layers`.  After construction
    the critics' parameters are views into ``self.flat`` (and ``self.target_flat``); values are kept, and
    SB3's modules, optimizer, ``state_dict`` and save/load go on working on the same parameter objects.
    """

    def __init__(self, layers: list, target_layers: list) -> None:
        self.relu = [relu for _, relu in layers]
        self.params = [p for linears, _ in layers for lin in linears for p in (lin.weight, lin.bias)]
        self.flat, self.w, self.b = self._bind(layers)
        self.target_flat, self.tw, self.tb = self._bind(target_layers)
        self.grad = th.zeros_like(self.flat)
        self.gw, self.gb = self._views(self.grad, layers)
        self._bind_grads(layers)
        self._layers = layers
        self._q1: tuple | None = None
        # cached views: they follow every in-place update of the flat storage
        self.wt = [w.transpose(1, 2) for w in self.w]
        self.bu = [b.unsqueeze(1) for b in self.b]
        self.twt = [w.transpose(1, 2) for w in self.tw]
        self.tbu = [b.unsqueeze(1) for b in self.tb]

    @staticmethod
    def _views(flat: Tensor, layers: list) -> tuple[list[Tensor], list[Tensor]]:
        ws, bs, offset = [], [], 0
        for linears, _ in layers:
            n, (out, inp) = len(linears), linears[0].weight.shape
            ws.append(flat[offset : offset + n * out * inp].view(n, out, inp))
            offset += n * out * inp
            bs.append(flat[offset : offset + n * out].view(n, out))
            offset += n * out
        return ws, bs

    def _bind(self, layers: list) -> tuple[Tensor, list[Tensor], list[Tensor]]:
        ref = layers[0][0][0].weight
        size = sum(len(lins) * (lins[0].weight.numel() + lins[0].bias.numel()) for lins, _ in layers)
        flat = th.empty(size, dtype=ref.dtype, device=ref.device)
        ws, bs = self._views(flat, layers)
        with th.no_grad():
            for (linears, _), w, b in zip(layers, ws, bs, strict=True):
                for k, lin in enumerate(linears):
                    w[k].copy_(lin.weight)
                    b[k].copy_(lin.bias)
                    lin.weight.data = w[k]
                    lin.bias.data = b[k]
        return flat, ws, bs

    def _bind_grads(self, layers: list) -> None:
        self._first_grad = self.gw[0][0]
        for (linears, _), gw, gb in zip(layers, self.gw, self.gb, strict=True):
            for k, lin in enumerate(linears):
                lin.weight.grad = self._first_grad if lin.weight is self.params[0] else gw[k]
                lin.bias.grad = gb[k]

    def bound(self, layers: list) -> bool:
        """Still the same modules on the same storage (a device move or reload would break this)."""
        return layers is self._layers and self.params[0].data_ptr() == self.flat.data_ptr()

    def target_q(self, x: Tensor) -> Tensor:
        """``(n, batch, 1)`` Q values of the target critics (no gradient)."""
        h = x.unsqueeze(0).expand(len(self.w[0]), -1, -1)
        for wt, bu, relu in zip(self.twt, self.tbu, self.relu, strict=True):
            h = th.baddbmm(bu, h, wt)
            if relu:
                h = h.relu_()
        return h

    def loss_and_grads(self, x: Tensor, target: Tensor) -> Tensor:
        """Sum over the critics of ``mse(Q_k(x), target)``; its gradient is written into the critics'
        ``.grad`` (overwritten, so no zeroing is needed)."""
        if self.params[0].grad is not self._first_grad:  # someone reset the grads: bind them again
            self._bind_grads(self._layers)
        inputs = [x.unsqueeze(0).expand(len(self.w[0]), -1, -1)]
        h = inputs[0]
        for wt, bu, relu in zip(self.wt, self.bu, self.relu, strict=True):
            h = th.baddbmm(bu, h, wt)
            if relu:
                h = h.relu_()
            inputs.append(h)
        diff = h - target
        batch = x.shape[0]
        loss = diff.square().sum() / batch
        g = diff.mul_(2.0 / batch)
        for layer in range(len(self.w) - 1, -1, -1):
            inp = inputs[layer]
            th.bmm(g.transpose(1, 2), inp, out=self.gw[layer])
            th.sum(g, 1, out=self.gb[layer])
            if layer:
                g = relu_backward(th.bmm(g, self.w[layer]), inp)
        return loss

    def q1_and_input_grad(self, x: Tensor, scale: float, columns: slice) -> tuple[Tensor, Tensor]:
        """``Q_1(x)`` and the gradient of ``scale * sum(Q_1(x))`` with respect to ``x[:, columns]``
        (no weight gradients: this is what the actor's loss needs from the critic)."""
        if self._q1 is None or self._q1[0] != columns:
            w1 = [w[0] for w in self.w]
            w1[0] = w1[0][:, columns]
            self._q1 = (columns, [w[0].T for w in self.w], [b[0] for b in self.b], w1)
        _, wt, b, w_back = self._q1
        inputs, h = [], x
        for layer_wt, layer_b, relu in zip(wt, b, self.relu, strict=True):
            inputs.append(h)
            h = th.addmm(layer_b, h, layer_wt)
            if relu:
                h = h.relu_()
        last = len(self.w) - 1
        g = (w_back[last] * scale).expand(x.shape[0], -1)  # d(scale q)/d(input of the last layer)
        for layer in range(last, 0, -1):
            g = relu_backward(g, inputs[layer]) if self.relu[layer - 1] else g
            g = g @ w_back[layer - 1]
        return h, g

    def polyak(self, tau: float) -> None:
        """``target <- (1 - tau) target + tau critic`` for every weight at once."""
        self.target_flat.lerp_(self.flat, tau)
