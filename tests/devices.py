"""Three photonic devices that are not MZI meshes and share no code with the simulator, as a lab would
write their drivers: nothing about their response is known to the package.  Each is ``n x n`` with read
noise, and offsets drawn per device; ``true_matrix(v)`` (noise-free) makes reachable targets."""

from __future__ import annotations

import numpy as np


class _Device:
    def __init__(self, n: int, n_controls: int, v_max: float, seed: int, noise: float = 1e-3) -> None:
        self.n_inputs = self.n_outputs = n
        self.n_controls = n_controls
        self.v_max, self.noise = v_max, noise
        self.rng = np.random.default_rng(seed)
        self._read = np.random.default_rng(seed + 1000)
        self._v = np.zeros(n_controls)

    @property
    def voltage_bounds(self):
        return np.zeros(self.n_controls), np.full(self.n_controls, self.v_max)

    def set_voltages(self, v):
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (self.n_controls,) or np.any(v < 0) or np.any(v > self.v_max):
            raise ValueError("voltages out of bounds")
        self._v = v.copy()

    def get_voltages(self):
        return self._v.copy()

    def measure(self, x):
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.n_inputs)
        y = x @ self.true_matrix(self._v).T
        return y + self._read.normal(0, self.noise * np.sqrt(self.n_inputs), y.shape)

    def true_matrix(self, v: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class RingBank(_Device):
    """A microring weight bank: one heater per weight; weight = 2 * Lorentzian drop - 1 of the ring's
    detuning, which grows with the heater power from a fabrication offset."""

    def __init__(self, n: int = 8, seed: int = 0) -> None:
        super().__init__(n, n * n, v_max=5.0, seed=seed)
        self.offset = self.rng.uniform(0.0, 0.3, n * n)  # detuning at 0 V, in linewidths
        self.kappa = self.rng.uniform(0.9, 1.1, n * n) * 3.0 / 25.0  # linewidths per V^2

    def true_matrix(self, v):
        detuning = self.offset + self.kappa * v**2
        return (2.0 / (1.0 + detuning**2) - 1.0).reshape(self.n_outputs, self.n_inputs)


class MixingCells(_Device):
    """Phase-change cells behind shared drivers: 40 controls for 64 weights, each driver moving a
    random pattern of cells by a sigmoid of its voltage with its own threshold."""

    def __init__(self, n: int = 8, controls: int = 40, seed: int = 1) -> None:
        super().__init__(n, controls, v_max=3.0, seed=seed)
        self.fixed = self.rng.normal(0, 0.2, (n, n))
        self.patterns = self.rng.normal(0, 1.0, (controls, n, n)) * (self.rng.random((controls, n, n)) < 0.3)
        self.threshold = self.rng.uniform(1.0, 2.0, controls)
        self.width = self.rng.uniform(0.3, 0.6, controls)

    def true_matrix(self, v):
        s = np.tanh((v - self.threshold) / self.width)
        return self.fixed + np.tensordot(s, self.patterns, axes=1)


class CrosstalkBank(_Device):
    """A thermally tuned weight bank whose heaters leak into their row neighbours (10 % of the power):
    weight = cos(0.9 pi * power / full power), not separable by control."""

    def __init__(self, n: int = 8, seed: int = 2) -> None:
        super().__init__(n, n * n, v_max=4.0, seed=seed)
        self.offset = self.rng.uniform(0.0, 0.1, n * n)

    def true_matrix(self, v):
        p = (v / self.v_max) ** 2
        grid = p.reshape(self.n_outputs, self.n_inputs)
        leak = np.zeros_like(grid)
        leak[:, 1:] += grid[:, :-1]
        leak[:, :-1] += grid[:, 1:]
        heat = self.offset.reshape(grid.shape) + (grid + 0.1 * leak) / 1.2
        return np.cos(0.9 * np.pi * heat)


def _row_leak(grid: np.ndarray) -> np.ndarray:
    """What each cell of a (rows, cols) grid receives from its row neighbours."""
    leak = np.zeros_like(grid)
    leak[:, 1:] += grid[:, :-1]
    leak[:, :-1] += grid[:, 1:]
    return leak


class DipBank(_Device):
    """Microrings whose resonance lies inside the heaters' range: weight = 1 - 2 x Lorentzian dip of the
    detuning, which crosses zero at a voltage of each ring's own (2-4 V of 5 V): not monotone in voltage,
    a dip about 0.7 V wide; 5 % of each heater's power leaks into its row neighbours."""

    def __init__(self, n: int = 8, seed: int = 3) -> None:
        super().__init__(n, n * n, v_max=5.0, seed=seed)
        self.offset = self.rng.uniform(-8.0, -2.0, n * n)  # detuning at 0 V, in linewidths
        self.kappa = self.rng.uniform(0.9, 1.1, n * n) * 12.0 / 25.0  # linewidths per V^2

    def true_matrix(self, v):
        power = (v**2).reshape(self.n_outputs, self.n_inputs)
        detuning = self.offset.reshape(power.shape) + self.kappa.reshape(power.shape) * (
            power + 0.05 * _row_leak(power)
        )
        return 1.0 - 2.0 / (1.0 + detuning**2)


class PeriodicBank(_Device):
    """Phase shifters read through an interferometer, one per weight: weight = cos(2 pi v / P + phi), the
    period P of each control its own and unknown (1.2-2 V over a 0-5 V range: 2.5 to 4 periods)."""

    def __init__(self, n: int = 8, seed: int = 4) -> None:
        super().__init__(n, n * n, v_max=5.0, seed=seed)
        self.period = self.rng.uniform(1.2, 2.0, n * n)
        self.phase = self.rng.uniform(0, 2 * np.pi, n * n)

    def true_matrix(self, v):
        return np.cos(2 * np.pi * v / self.period + self.phase).reshape(self.n_outputs, self.n_inputs)


class SaturatingBank(_Device):
    """Absorption cells that saturate: weight = tanh((drive - t) / w), a threshold t near the middle of
    the range and a steep width (0.2-0.4 V of 3 V); each cell's drive takes 5 % of its row neighbours'."""

    def __init__(self, n: int = 8, seed: int = 5) -> None:
        super().__init__(n, n * n, v_max=3.0, seed=seed)
        self.threshold = self.rng.uniform(1.0, 2.0, n * n).reshape(n, n)
        self.width = self.rng.uniform(0.2, 0.4, n * n).reshape(n, n)

    def true_matrix(self, v):
        drive = v.reshape(self.n_outputs, self.n_inputs)
        drive = drive + 0.05 * _row_leak(drive)
        return np.tanh((drive - self.threshold) / self.width)


FAMILIES = (RingBank, MixingCells, CrosstalkBank, DipBank, PeriodicBank, SaturatingBank)


def reachable_target(device: _Device, seed: int) -> np.ndarray:
    """The noise-free matrix at random voltages: a target the device can realize."""
    v = np.random.default_rng(seed).uniform(0, device.v_max, device.n_controls)
    return device.true_matrix(v)
