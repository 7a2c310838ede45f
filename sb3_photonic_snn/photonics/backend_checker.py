"""``check_backend``: a check of a user-written backend against the protocol, in the spirit of SB3's
``check_env``.  It costs a few measurements and leaves the chip at the voltages it found.  No RL imports.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from sb3_photonic_snn.photonics.counts import is_count

MEMBERS = ("n_inputs", "n_outputs", "n_controls", "voltage_bounds", "set_voltages", "get_voltages", "measure")


class BackendError(ValueError):
    """A backend that breaks the protocol; the message lists every problem found."""


def check_backend(backend: Any, measure: bool = True) -> None:
    """Raise :class:`BackendError` unless ``backend`` keeps the protocol of
    :class:`~sb3_photonic_snn.photonics.PhotonicBackend`: positive integer sizes, finite bounds with
    ``low < high`` for every control, ``set_voltages`` that refuses values outside the bounds (never
    clamps) and ``get_voltages`` that returns what was set; with ``measure=True`` also readings of shape
    ``(batch, n_outputs)`` that are finite, for the unit inputs and for a batch of three.  Warns when a
    ``phase_law`` gives a control less than 4 pi of drive phase over its range.

    :param backend: the object to check (a lab's driver, a ``SimulatedChip``, a ``RemoteChip``...).
    :param measure: also take a few measurements (False: only sizes, bounds and voltages).
    :raises BackendError: listing every breach found.
    """
    missing = [m for m in MEMBERS if not hasattr(backend, m)]
    if missing:
        raise BackendError(f"{type(backend).__name__} lacks protocol member(s) {missing}")
    problems = _sizes(backend)
    if problems:
        raise BackendError(_message(backend, problems))
    lo, hi = (np.asarray(b, dtype=np.float64) for b in backend.voltage_bounds)
    problems = _bounds(backend, lo, hi)
    if problems:
        raise BackendError(_message(backend, problems))
    _warn_short_span(backend, lo, hi)
    found = np.asarray(backend.get_voltages(), dtype=np.float64).copy()
    try:
        problems = _voltages(backend, lo, hi) + (_readings(backend) if measure else [])
    finally:
        if found.shape == lo.shape and np.all((found >= lo) & (found <= hi)):
            backend.set_voltages(found)
    if problems:
        raise BackendError(_message(backend, problems))


def _warn_short_span(backend: Any, lo: np.ndarray, hi: np.ndarray) -> None:
    """Warn when the datasheet law (``phase_law``, if any) gives some control less than the 4 pi of drive
    phase an MZI needs for a full turn: calibration then cannot reach every setting."""
    law = getattr(backend, "phase_law", None)
    if law is None or not hasattr(law, "phase"):
        return
    span = np.abs(np.asarray(law.phase(hi), dtype=np.float64) - np.asarray(law.phase(lo), dtype=np.float64))
    short = span < 4 * math.pi * (1 - 1e-9)
    if np.any(short):
        warnings.warn(
            f"{type(backend).__name__}: {int(short.sum())} of {len(span)} controls span only "
            f"{float(span.min()) / math.pi:.2f} pi of drive phase under its phase_law; an MZI needs 4 pi "
            "(docs/hardware-api.md), so some settings are out of reach",
            UserWarning,
            stacklevel=3,
        )


def _message(backend: Any, problems: list[str]) -> str:
    return f"{type(backend).__name__} breaks the backend protocol: " + "; ".join(problems)


def _sizes(backend: Any) -> list[str]:
    problems = []
    for name in ("n_inputs", "n_outputs", "n_controls"):
        value = getattr(backend, name)
        if not is_count(value):
            problems.append(f"{name} must be an int >= 1, got {value!r}")
    return problems


def _bounds(backend: Any, lo: np.ndarray, hi: np.ndarray) -> list[str]:
    shape = (backend.n_controls,)
    if lo.shape != shape or hi.shape != shape:
        return [f"voltage_bounds must be two arrays of shape {shape}, got {lo.shape} and {hi.shape}"]
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return ["voltage_bounds must be finite"]
    if np.any(lo >= hi):
        return [f"voltage_bounds need low < high for every control ({int(np.sum(lo >= hi))} are not)"]
    return []


def _voltages(backend: Any, lo: np.ndarray, hi: np.ndarray) -> list[str]:
    problems = []
    mid = lo + 0.5 * (hi - lo)
    backend.set_voltages(mid)
    got = np.asarray(backend.get_voltages(), dtype=np.float64)
    if got.shape != mid.shape or not np.allclose(got, mid, rtol=1e-6, atol=1e-9 * float(np.max(hi - lo))):
        problems.append("get_voltages does not return the voltages just set")
    for label, bad in (("above the upper", hi + 0.1 * (hi - lo)), ("below the lower", lo - 0.1 * (hi - lo))):
        try:
            backend.set_voltages(bad)
        except Exception:
            continue
        problems.append(f"set_voltages accepted voltages {label} bound (it must raise, never clamp)")
    backend.set_voltages(mid)
    return problems


def _readings(backend: Any) -> list[str]:
    problems = []
    for x in (np.eye(backend.n_inputs), np.random.default_rng(0).uniform(-1, 1, (3, backend.n_inputs))):
        y = np.asarray(backend.measure(x))
        if y.shape != (len(x), backend.n_outputs):
            problems.append(
                f"measure of {len(x)} inputs returned shape {y.shape}, not {(len(x), backend.n_outputs)}"
            )
        elif not np.all(np.isfinite(y)):
            problems.append("measure returned non-finite readings")
    return problems
