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
    """A JSON-ready description: the backend's own ``describe()`` if it has one, else its sizes.

    :param backend: the chip.
    """
    describe = getattr(backend, "describe", None)
    if callable(describe):
        return dict(describe())
    return {
        "backend": type(backend).__name__,
        "n_inputs": backend.n_inputs,
        "n_outputs": backend.n_outputs,
        "n_controls": backend.n_controls,
    }


def load_backend(spec: str) -> PhotonicBackend:
    """The backend a lab's factory builds, named by import path: ``"module:factory"`` calls
    ``module.factory()`` (no arguments) and checks the result against the protocol.

    This runs the lab's own code, as any driver does: name only modules you trust.  Nothing in ``spec``
    is evaluated; it is split at the colon, the module imported, the attribute looked up and called.

    :param spec: ``"package.module:factory"``; the module is searched on ``sys.path`` (the working
        folder first, for ``python -m``).
    :return: the backend, checked by :func:`~sb3_photonic_snn.photonics.check_backend` without
        measurements.
    :raises BackendError: for a malformed spec, a module or factory that cannot be found, a factory
        that fails, or a result that breaks the protocol.
    """
    import importlib

    from sb3_photonic_snn.photonics.backend_checker import BackendError, check_backend

    module_name, sep, attr = str(spec).partition(":")
    if not sep or not module_name or not attr.isidentifier():
        raise BackendError(f"--backend must be 'module:factory' (a driver's import path), got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise BackendError(f"cannot import the backend module {module_name!r}: {err}") from err
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise BackendError(f"{module_name} has no callable {attr!r} to build the backend")
    try:
        backend = factory()
    except Exception as err:  # the lab's code: report what it raised, whatever it is
        raise BackendError(f"{spec}() failed: {type(err).__name__}: {err}") from err
    check_backend(backend, measure=False)
    return backend


def same_chip(saved: dict[str, Any], backend: PhotonicBackend) -> list[str]:
    """How ``backend`` differs from the ``saved`` description of the chip a model was mapped on: the
    identity fields both descriptions hold (backend class, serial, topology, size, preset, seed).

    :param saved: the description stored with the model (``describe_backend`` at save time).
    :param backend: the backend being attached now.
    :return: one line per field that differs; empty when none does.
    """
    now = describe_backend(backend)
    keys = ("backend", "serial", "topology", "n", "preset", "seed", "n_inputs", "n_outputs", "n_controls")
    return [
        f"{k}: saved {saved[k]!r}, now {now[k]!r}"
        for k in keys
        if k in saved and k in now and saved[k] != now[k]
    ]
