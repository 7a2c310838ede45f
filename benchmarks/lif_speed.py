"""Our layer-major LIF against snntorch's ``Leaky`` in the same actor, forward + backward.

    python benchmarks/lif_speed.py [--T 1 4] [--batch 256]

Both actors compute ``obs(17) -> 16 -> LIF -> 16 -> LIF -> mean over T -> 6``, hard reset, ATan surrogate,
beta = 0.5; the snntorch one steps time in the outer loop as its docs do.  Needs ``pip install snntorch``
(not a dependency of the package).  Writes ``benchmarks/out/lif_speed.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch as th
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import median_seconds, write_json

from sb3_photonic_snn.snn import LIF


class Ours(nn.Module):
    def __init__(self, T: int) -> None:
        super().__init__()
        self.T, self.l1, self.l2, self.out = T, nn.Linear(17, 16), nn.Linear(16, 16), nn.Linear(16, 6)
        self.n1, self.n2 = LIF(), LIF()

    def forward(self, x: th.Tensor) -> th.Tensor:
        s1 = self.n1(self.l1(x), time_steps=self.T)
        s2 = self.n2(self.l2(s1.reshape(-1, 16)).reshape(self.T, x.shape[0], 16))
        return th.tanh(self.out(s2.mean(0)))


class Snntorch(nn.Module):
    def __init__(self, T: int) -> None:
        super().__init__()
        import snntorch as snn
        from snntorch import surrogate

        grad = surrogate.atan(alpha=2.0)
        self.T, self.l1, self.l2, self.out = T, nn.Linear(17, 16), nn.Linear(16, 16), nn.Linear(16, 6)
        self.n1 = snn.Leaky(beta=0.5, threshold=1.0, spike_grad=grad, reset_mechanism="zero")
        self.n2 = snn.Leaky(beta=0.5, threshold=1.0, spike_grad=grad, reset_mechanism="zero")

    def forward(self, x: th.Tensor) -> th.Tensor:
        m1, m2 = self.n1.reset_mem(), self.n2.reset_mem()
        total = 0
        for _ in range(self.T):
            s1, m1 = self.n1(self.l1(x), m1)
            s2, m2 = self.n2(self.l2(s1), m2)
            total = total + s2
        return th.tanh(self.out(total / self.T))


def time_us(model: nn.Module, x: th.Tensor, repeats: int = 300) -> tuple[float, float]:
    def fwd_bwd() -> None:
        model.zero_grad()
        model(x).sum().backward()

    def fwd() -> None:
        with th.no_grad():
            model(x)

    return 1e6 * median_seconds(fwd_bwd, repeats, 20), 1e6 * median_seconds(fwd, repeats, 20)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--T", type=int, nargs="+", default=[1, 4])
    p.add_argument("--batch", type=int, default=256)
    args = p.parse_args()
    th.set_num_threads(1)
    rows = []
    for T in args.T:
        for batch in (1, args.batch):
            x = th.randn(batch, 17) * 2
            ours = time_us(Ours(T), x)
            theirs = time_us(Snntorch(T), x)
            rows.append(
                dict(
                    T=T,
                    batch=batch,
                    ours_train_us=round(ours[0], 1),
                    snntorch_train_us=round(theirs[0], 1),
                    ours_infer_us=round(ours[1], 1),
                    snntorch_infer_us=round(theirs[1], 1),
                    train_speedup=round(theirs[0] / ours[0], 2),
                    infer_speedup=round(theirs[1] / ours[1], 2),
                )
            )
            print(rows[-1], flush=True)
    out = write_json("lif_speed.json", {"command": " ".join(sys.argv), "rows": rows})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
