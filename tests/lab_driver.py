"""A lab's own chip driver, as a user writes one from docs/hardware-api.md: not an MZI mesh and not a
``SimulatedChip``.  Each reading is ``x @ W(v).T`` with ``W_ij = cos(pi v_ij / span)``, one control per
weight, so every matrix with entries in [-1, 1] is reachable.  ``make_chip`` is the factory the command
line names (``--backend lab_driver:make_chip``); every chip it builds is kept in ``BUILT``."""

from __future__ import annotations

import numpy as np

BUILT: list[LabChip] = []


class LabChip:
    def __init__(self, n: int = 8, span: float = 5.0, serial: str = "LAB-0001") -> None:
        self.n_inputs = self.n_outputs = n
        self.n_controls = n * n
        self.span, self.serial = span, serial
        self._v = np.zeros(self.n_controls)
        self.measured_vectors = 0

    @property
    def voltage_bounds(self):
        return np.zeros(self.n_controls), np.full(self.n_controls, self.span)

    def set_voltages(self, v):
        v = np.asarray(v, dtype=np.float64)
        lo, hi = self.voltage_bounds
        if v.shape != (self.n_controls,) or np.any(v < lo) or np.any(v > hi):
            raise ValueError("voltages out of bounds")
        self._v = v.copy()

    def get_voltages(self):
        return self._v.copy()

    def matrix(self) -> np.ndarray:
        return np.cos(np.pi * self._v / self.span).reshape(self.n_outputs, self.n_inputs)

    def measure(self, x):
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.n_inputs)
        self.measured_vectors += len(x)
        return x @ self.matrix().T

    def describe(self) -> dict:
        return {
            "backend": "LabChip",
            "serial": self.serial,
            "n_inputs": self.n_inputs,
            "n_outputs": self.n_outputs,
            "n_controls": self.n_controls,
        }


def make_chip() -> LabChip:
    chip = LabChip()
    BUILT.append(chip)
    return chip
