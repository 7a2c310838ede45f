"""A callback that sends this process SIGINT (what Ctrl-C sends) at the step named by the environment
variable ``INTERRUPT_AT``, and never when it is unset: the train command's ``-params
"callback:'interrupting.InterruptAt'"`` with this folder on ``PYTHONPATH``."""

import os
import signal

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
