"""The fast path: SB3's TD3 math with fewer torch ops (what costs time at the paper's sizes is per-op
overhead, not arithmetic).

* ``step.py``: :class:`FastPath`, the TD3 update and the rollout action of one model.
* ``passes.py``: hand-written forward and backward passes of the actor and the twin critics.
* ``kernels.py``: the replay sample, fused Adam, Polyak averaging and the mode-switch shortcut.

Tests compare each piece with SB3's own code or with autograd; ``fast=False`` on the model runs SB3's.
"""

from sb3_photonic_snn.fast.step import FastPath

__all__ = ["FastPath"]
