"""The backend protocol that calibration and the RL code talk to.

A lab with a real chip implements :class:`PhotonicBackend` around its driver; everything upstream
(calibration, the hardware layer, the callbacks) uses only these members, plus two optional extras a
backend may offer: ``phase_law`` (its datasheet voltage-to-phase law) and ``topology`` (its mesh design),
which enable the model-based start.  See ``docs/hardware-api.md``.  No RL imports.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch as th


@runtime_checkable
class PhotonicBackend(Protocol):
    """What a chip offers: controls with bounds, and batched measurements.

    ``measure(x)`` takes input amplitudes ``(batch, n_inputs)`` and returns readings ``(batch, n_outputs)``
    (coherent, signed field, in the same units for every call).  ``set_voltages`` raises on values
    outside ``voltage_bounds``; it never clamps.
    """

    @property
    def n_inputs(self) -> int: ...

    @property
    def n_outputs(self) -> int: ...

    @property
    def n_controls(self) -> int: ...

    @property
    def voltage_bounds(self) -> tuple[np.ndarray, np.ndarray]: ...

    def set_voltages(self, v: np.ndarray) -> None: ...

    def get_voltages(self) -> np.ndarray: ...

    def measure(self, x: np.ndarray | th.Tensor) -> np.ndarray: ...


def describe_backend(backend: PhotonicBackend) -> dict[str, Any]:
    """A JSON-ready description: the backend's own ``describe()`` if it has one, else its sizes."""
    describe = getattr(backend, "describe", None)
    if callable(describe):
        return dict(describe())
    return {
        "backend": type(backend).__name__,
        "n_inputs": backend.n_inputs,
        "n_outputs": backend.n_outputs,
        "n_controls": backend.n_controls,
    }
