"""Ctrl-C at a chosen moment, named by the environment variable ``INTERRUPT_AT`` (never when it is
unset): a callback that sends this process SIGINT at that step (the train command's ``-params
"callback:'interrupting.InterruptAt'"`` with this folder on ``PYTHONPATH``), and a chip whose that many-th
reading is interrupted (``--backend interrupting:make_chip``: a :class:`fakes.InterruptedChip`)."""

import os
import signal

from fakes import InterruptedChip
from stable_baselines3.common.callbacks import BaseCallback


class InterruptAt(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        at = os.environ.get("INTERRUPT_AT")
        self.at = None if at is None else int(at)

    def _on_step(self) -> bool:
        if self.at is not None and self.num_timesteps == self.at:
            os.kill(os.getpid(), signal.SIGINT)  # Python raises KeyboardInterrupt at the next bytecode
        return True


def make_chip() -> InterruptedChip:
    return InterruptedChip()
