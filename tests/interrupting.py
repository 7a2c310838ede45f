"""Ctrl-C at a chosen moment, named by the environment variable ``INTERRUPT_AT`` (never when it is
unset): a callback that sends this process SIGINT at that step (the train command's ``-params
"callback:'interrupting.InterruptAt'"`` with this folder on ``PYTHONPATH``), and a chip whose that many-th
reading is interrupted (``--backend interrupting:make_chip``)."""

import os
import signal

from stable_baselines3.common.callbacks import BaseCallback

from sb3_photonic_snn.photonics import SimulatedChip


class InterruptAt(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        at = os.environ.get("INTERRUPT_AT")
        self.at = None if at is None else int(at)

    def _on_step(self) -> bool:
        if self.at is not None and self.num_timesteps == self.at:
            os.kill(os.getpid(), signal.SIGINT)  # Python raises KeyboardInterrupt at the next bytecode
        return True


class InterruptedChip(SimulatedChip):
    """A simulated 4x4 chip whose ``measure`` raises KeyboardInterrupt (what Python's SIGINT handler
    raises) at call ``INTERRUPT_AT``, and never when it is unset."""

    def __init__(self) -> None:
        super().__init__("paper", 4, "typical", seed=0)
        at = os.environ.get("INTERRUPT_AT")
        self.at, self.calls = None if at is None else int(at), 0

    def measure(self, x):
        self.calls += 1
        if self.at is not None and self.calls == self.at:
            raise KeyboardInterrupt
        return super().measure(x)


def make_chip() -> InterruptedChip:
    return InterruptedChip()
