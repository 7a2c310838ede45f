"""Every fake chip of the suite, in one place: objects that implement the backend protocol (``n_inputs``,
``n_outputs``, ``n_controls``, ``voltage_bounds``, ``set_voltages``, ``get_voltages``, ``measure``) or
subclass :class:`SimulatedChip`, each written for a test and named for what it fakes.

Grouped by what they fake:

- lab drivers written from the protocol alone (not a ``SimulatedChip``), each with its own law ``W(v)``;
- drivers that break the protocol, one way each, for ``check_backend``;
- stand-ins that expose parts of a simulated chip (its protocol, its phase law) and nothing else;
- simulated chips that count or record what they are sent;
- simulated chips whose readings fail, or whose driver is lost or interrupted;
- simulated chips whose voltage range differs from the simulator's.

The three device families that are not MZI meshes live in ``devices.py`` (the benchmarks import them);
``LinearDevice`` here is a fourth, for the identified model's exact checks.  ``lab_driver.py`` and
``interrupting.py`` keep the factories the command line names (``--backend lab_driver:make_chip``,
``--backend interrupting:make_chip``) and build the chips defined here."""

from __future__ import annotations

import os

import numpy as np
from devices import _Device

from sb3_photonic_snn.photonics import SimulatedChip

# --- lab drivers written from the protocol alone -------------------------------------------------------


class LabChip:
    """A lab's own chip driver, as a user writes one from docs/hardware-api.md: not an MZI mesh and not a
    ``SimulatedChip``.  Each reading is ``x @ W(v).T`` with ``W_ij = cos(pi v_ij / span)``, one control
    per weight, so every matrix with entries in [-1, 1] is reachable (``lab_driver.make_chip`` builds
    one)."""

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


class MatrixBackend(LabChip):
    """A backend written from the protocol alone: ``W(v) = A * cos(pi v / span)`` per column (the lab
    driver's bounds and voltage checks, one control per column)."""

    def __init__(self, n: int = 4, span: float = 5.0) -> None:
        super().__init__(n=n, span=span)
        self.n_controls = n
        self._v = np.zeros(n)
        self.a = np.random.default_rng(0).normal(size=(n, n))

    def measure(self, x):
        return np.asarray(x) @ (self.a * np.cos(np.pi * self._v / self.span)).T


class TinyBackend:
    """A 3x3 'chip': W(v) = diag(cos v[:3]) @ rot(v[3]) — not a SimulatedChip; with ``fail_after``, the
    driver loses the chip after that many measurements."""

    n_inputs = n_outputs = 3
    n_controls = 4

    def __init__(self, fail_after: int | None = None) -> None:
        self.v = np.zeros(4)
        self.calls = 0
        self.fail_after = fail_after

    @property
    def voltage_bounds(self):
        return np.zeros(4), np.full(4, 6.0)

    def set_voltages(self, v):
        lo, hi = self.voltage_bounds
        if np.any(v < lo) or np.any(v > hi):
            raise ValueError("out of bounds")
        self.v = np.array(v, dtype=float)

    def get_voltages(self):
        return self.v.copy()

    def matrix(self, v):
        c, s = np.cos(v[3]), np.sin(v[3])
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        return np.diag(np.cos(v[:3])) @ rot

    def measure(self, x):
        self.calls += 1
        if self.fail_after is not None and self.calls > self.fail_after:
            raise RuntimeError("driver lost the chip")
        return np.asarray(x) @ self.matrix(self.v).T


class DescribedBackend(TinyBackend):
    """A :class:`TinyBackend` that describes its state (its count of measurements), until it is lost."""

    def describe(self):
        if self.fail_after is not None and self.calls > self.fail_after:
            raise RuntimeError("no answer")
        return {"backend": "DescribedBackend", "calls": self.calls}


class RangeBackend:
    """A lab-like backend without a phase law: voltages 0..v_max, ``W(v) = A cos(pi v / v_max)`` per
    column (the same device at any voltage scale)."""

    def __init__(self, v_max: float, n: int = 4) -> None:
        self.n_inputs = self.n_outputs = self.n_controls = n
        self.v_max, self.v = v_max, np.zeros(n)
        self.a = np.random.default_rng(4).normal(size=(n, n))

    @property
    def voltage_bounds(self):
        return np.zeros(self.n_controls), np.full(self.n_controls, self.v_max)

    def matrix(self, v):
        return self.a * np.cos(np.pi * np.asarray(v) / self.v_max)

    def set_voltages(self, v):
        v = np.asarray(v, dtype=np.float64)
        if np.any(v < 0) or np.any(v > self.v_max):
            raise ValueError("out of range")
        self.v = v.copy()

    def get_voltages(self):
        return self.v.copy()

    def measure(self, x):
        return np.asarray(x) @ self.matrix(self.v).T


class LoggingRangeBackend(RangeBackend):
    """A :class:`RangeBackend` that keeps every setting it is sent, in order (the search's start comes
    after the settings of the protocol check that a calibration runs first)."""

    def __init__(self, v_max: float, n: int = 4) -> None:
        super().__init__(v_max, n)
        self.sent: list[np.ndarray] = []

    def set_voltages(self, v):
        super().set_voltages(v)
        self.sent.append(self.v.copy())


class NoisyBackend:
    """Identity 3x3 'chip' with a different read-noise std on each output; bounds [1, 6] V."""

    n_inputs = n_outputs = n_controls = 3
    voltage_bounds = (np.ones(3), np.full(3, 6.0))

    def __init__(self, noise=(0.01, 0.1, 0.5)) -> None:
        self.noise, self.rng, self.v = np.asarray(noise), np.random.default_rng(0), np.ones(3)

    def set_voltages(self, v):
        self.v = np.asarray(v, dtype=float)

    def get_voltages(self):
        return self.v.copy()

    def measure(self, x):
        x = np.asarray(x, dtype=float)
        return x + self.rng.normal(size=x.shape) * self.noise


class RecordingBackend(NoisyBackend):
    """A noiseless 3x3 'chip' W(v) = diag(cos v) (bounds [1, 6] V, no phase law) that records every
    setting it is given."""

    def __init__(self) -> None:
        super().__init__(noise=(0.0, 0.0, 0.0))
        self.settings: list[np.ndarray] = []

    def set_voltages(self, v):
        lo, hi = self.voltage_bounds
        if np.any(np.asarray(v) < lo) or np.any(np.asarray(v) > hi):
            raise ValueError("outside the bounds")
        super().set_voltages(v)
        self.settings.append(self.v.copy())

    def measure(self, x):
        return np.asarray(x, dtype=float) * np.cos(self.v)


class OneKnobBackend(RecordingBackend):
    """One control, one input, two outputs: y = x [cos t + 0.4 sin t, 0.5 + 0.3 sin t], t = 2 pi (V - 1) / 5
    (half the range-scaled coordinate u, as an MZI's half-phase); |y|^2 has both second harmonics."""

    n_inputs, n_outputs, n_controls = 1, 2, 1
    voltage_bounds = (np.ones(1), np.full(1, 6.0))

    def measure(self, x):
        t = 2 * np.pi * (self.v[0] - 1.0) / 5.0
        return np.asarray(x, dtype=float) @ np.array([[np.cos(t) + 0.4 * np.sin(t), 0.5 + 0.3 * np.sin(t)]])


class PlainBackend:
    """A protocol backend with no describe(): y = x @ W.T with W fixed, bounds [lo, hi] per control."""

    def __init__(self, n_in=3, n_out=2, lo=None, hi=None):
        self.n_inputs, self.n_outputs, self.n_controls = n_in, n_out, 4
        self.lo = np.zeros(4) if lo is None else np.asarray(lo, dtype=np.float64)
        self.hi = np.full(4, 10.8) if hi is None else np.asarray(hi, dtype=np.float64)
        self._v = self.lo.copy()
        self.measured = 0

    @property
    def voltage_bounds(self):
        return self.lo, self.hi

    def set_voltages(self, v):
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (4,) or np.any(v < self.lo) or np.any(v > self.hi):
            raise ValueError("out of bounds")
        self._v = v.copy()

    def get_voltages(self):
        return self._v.copy()

    def measure(self, x):
        x = np.asarray(x, dtype=np.float64)
        self.measured += len(x)
        return x @ np.ones((self.n_outputs, self.n_inputs)).T


class LinearDevice(_Device):
    """``W(v) = W0 + sum_k v_k A_k`` without noise: the separable model with linear responses (a device of
    ``devices.py``'s kind, 3x3 with 4 controls)."""

    def __init__(self) -> None:
        super().__init__(3, 4, v_max=2.0, seed=5, noise=0.0)
        self.w0 = self.rng.normal(size=(3, 3))
        self.a = self.rng.normal(size=(4, 3, 3))

    def true_matrix(self, v):
        return self.w0 + np.tensordot(v, self.a, axes=1)


# --- drivers that break the protocol, one way each -----------------------------------------------------


class ClampingBackend(MatrixBackend):
    """A :class:`MatrixBackend` that clamps voltages outside its bounds instead of refusing them."""

    def set_voltages(self, v):
        lo, hi = self.voltage_bounds
        self._v = np.clip(np.asarray(v, dtype=np.float64), lo, hi)


class ForgetfulBackend(MatrixBackend):
    """A :class:`MatrixBackend` whose ``get_voltages`` always reads back zeros."""

    def get_voltages(self):
        return np.zeros(self.n_controls)


class WrongShapeBackend(MatrixBackend):
    """A :class:`MatrixBackend` that returns only the first two outputs of each reading."""

    def measure(self, x):
        return super().measure(x)[:, :2]


class NaNBackend(MatrixBackend):
    """A :class:`MatrixBackend` whose every reading is NaN."""

    def measure(self, x):
        return super().measure(x) * np.nan


class BadBoundsBackend(MatrixBackend):
    """A :class:`MatrixBackend` whose lower and upper bounds are equal (0 V): no range at all."""

    @property
    def voltage_bounds(self):
        return np.zeros(self.n_controls), np.zeros(self.n_controls)


class LowClampBackend(PlainBackend):
    """A :class:`PlainBackend` that refuses voltages above its bounds but clamps those below them."""

    def set_voltages(self, v):
        v = np.asarray(v, dtype=np.float64)
        if np.any(v > self.hi):
            raise RuntimeError("above")  # any exception is a refusal
        self._v = np.maximum(v, self.lo)


class Float32ReadbackBackend(PlainBackend):
    """A :class:`PlainBackend` that reads its voltages back in single precision (within the tolerance)."""

    def get_voltages(self):
        return self._v.astype(np.float32)


class OffReadbackBackend(PlainBackend):
    """A :class:`PlainBackend` that reads its voltages back a relative 1e-4 off."""

    def get_voltages(self):
        return self._v * (1 + 1e-4)


class ShortReadbackBackend(PlainBackend):
    """A :class:`PlainBackend` that reads back 3 of its 4 voltages."""

    def get_voltages(self):
        return self._v[:3]


class FixedRowsBackend(PlainBackend):
    """A :class:`PlainBackend` that returns as many readings as it has inputs, whatever it is sent: right
    for the unit inputs only."""

    def measure(self, x):
        return np.zeros((self.n_inputs, self.n_outputs))


class ClampAndShortBackend(PlainBackend):
    """A :class:`PlainBackend` that clamps voltages outside its bounds and returns one reading too few."""

    def set_voltages(self, v):
        self._v = np.clip(np.asarray(v, dtype=np.float64), self.lo, self.hi)

    def measure(self, x):
        return super().measure(x)[:-1]


class UnsetBackend(PlainBackend):
    """A :class:`PlainBackend` that reports no voltages until some are set."""

    def __init__(self):
        super().__init__()
        self._v = np.zeros(0)


# --- parts of a simulated chip, and nothing else --------------------------------------------------------


class ProtocolOnlyDriver:
    """A simulated chip seen through the protocol alone, plus the two datasheet extras (``topology``,
    ``phase_law``): no ``describe``, no simulator internals."""

    def __init__(self, chip: SimulatedChip) -> None:
        self.n_inputs, self.n_outputs, self.n_controls = chip.n_inputs, chip.n_outputs, chip.n_controls
        self.voltage_bounds, self.topology, self.phase_law = (
            chip.voltage_bounds,
            chip.topology,
            chip.phase_law,
        )
        self.set_voltages, self.get_voltages, self.measure = (
            chip.set_voltages,
            chip.get_voltages,
            chip.measure,
        )


class PhaseLawOnly:
    """A backend with a phase law and no topology (a lab driver's datasheet): only ``phase_law``."""

    def __init__(self, phase_law) -> None:
        self.phase_law = phase_law


# --- simulated chips that count or record what they are sent --------------------------------------------


class CountingChip(SimulatedChip):
    """A simulated chip that counts its ``measure`` calls."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.measure_calls = 0

    def measure(self, x):
        self.measure_calls += 1
        return super().measure(x)


class RecordingChip(SimulatedChip):
    """A simulated chip that records every setting it is given, in ``settings`` (those of its own
    construction included)."""

    def set_voltages(self, v):
        super().set_voltages(v)
        self.settings = [*getattr(self, "settings", []), np.array(v, dtype=float)]


class SeenInputsChip(SimulatedChip):
    """A simulated chip that keeps the inputs of every measurement, and can fail after some."""

    def __init__(self, *args, fail_after: int | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.seen: list[np.ndarray] = []
        self.fail_after = fail_after

    def measure(self, x):
        if self.fail_after is not None and len(self.seen) >= self.fail_after:
            raise RuntimeError("driver lost the chip")
        self.seen.append(np.array(x, dtype=np.float64))
        return super().measure(x)


# --- simulated chips whose readings fail, or whose driver is lost or interrupted ------------------------


class BrokenReadingsChip(SimulatedChip):
    """A simulated chip whose readings go bad: 'nan', 'inf', 'shape' (one output short) or 'zero' (a dark
    chip)."""

    def __init__(self, fault: str, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.fault = fault

    def measure(self, x):
        y = super().measure(x)
        if self.fault == "shape":
            return y[:, :-1]
        if self.fault == "zero":  # a dark chip: valid readings, no light
            return np.zeros_like(y)
        y[0, 0] = np.nan if self.fault == "nan" else np.inf
        return y


class LostAtChip(SimulatedChip):
    """A driver that loses the chip at its ``lost_at``-th measurement (counted from 1), or never."""

    def __init__(self, lost_at: int | None, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.lost_at, self.calls = lost_at, 0

    def measure(self, x):
        self.calls += 1
        if self.lost_at is not None and self.calls >= self.lost_at:
            raise RuntimeError("the driver lost the chip")
        return super().measure(x)


class InterruptedChip(SimulatedChip):
    """A simulated 4x4 chip whose ``measure`` raises KeyboardInterrupt (what Python's SIGINT handler
    raises) at call ``INTERRUPT_AT``, and never when it is unset (``interrupting.make_chip`` builds
    one)."""

    def __init__(self) -> None:
        super().__init__("paper", 4, "typical", seed=0)
        at = os.environ.get("INTERRUPT_AT")
        self.at, self.calls = None if at is None else int(at), 0

    def measure(self, x):
        self.calls += 1
        if self.at is not None and self.calls == self.at:
            raise KeyboardInterrupt
        return super().measure(x)


# --- simulated chips whose voltage range differs from the simulator's -----------------------------------


class ShortRangeChip(SimulatedChip):
    """A simulated chip whose controls stop at 80 % of the voltage range: under 4 pi of phase."""

    @property
    def voltage_bounds(self):
        lo, hi = super().voltage_bounds
        return lo, lo + 0.8 * (hi - lo)


class RaisedFloorChip(SimulatedChip):
    """A simulated chip whose controls start at V_pi: each phase range is [pi, phase(V_max)]."""

    @property
    def voltage_bounds(self):
        lo, hi = super().voltage_bounds
        return np.full_like(lo, self.phase_law.voltage(np.pi)), hi
