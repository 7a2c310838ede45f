"""What a calibration produced, saved as CSV, JSON and .npy (never pickle).  No RL imports."""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


class CalibrationFailed(ValueError):
    """A calibration that must not go on the chip; ``result`` is what it produced.

    :param message: why.
    :param result: what was measured.
    """

    def __init__(self, message: str, result: CalibrationResult) -> None:
        super().__init__(message)
        self.result = result


@dataclass
class CalibrationResult:
    """What a calibration produced; ``save``/``load`` use CSV, JSON and .npy only.

    :param voltages: the chosen setting, one voltage per control.
    :param equivalent: the hardware-equivalent matrix, gain times the measured matrix (out, in).
    :param gain: the least-squares scale of the measured matrix onto the target.
    :param cosine: of the final, freshly measured matrix to the target.
    :param cosine_history: one cosine per step (start, sweeps, Newton steps, SPGD iterations).
    :param nmse_history: ``1 - cos^2`` per step.
    :param measurements_history: the measurement count after each step.
    :param n_measurements: every input vector sent through the chip, characterization included.
    :param wall_time_s: the run's wall time.
    :param seed: the calibration's seed.
    :param backend: the backend's description.
    :param settings: the resolved settings.
    :param error: what the backend raised, when it failed mid-run (the best setting is kept).
    :param read_noise_std: each output's read-noise std in the equivalent's units.
    :param read_snr: one reading's signal-to-noise ratio at the final setting (from its repeated reads).
    :param stop: what ended SPGD: ``iterations``, ``tol``, ``plateau at iteration K`` or ``error``.
    :param ceiling: the best cosine the topology allows this target, when known.
    :param warning: set when the result is far below its ceiling or its start.
    :param tiles: a tiled layer's per-tile records.
    """

    voltages: np.ndarray
    equivalent: np.ndarray  # gain * measured matrix, (out, in)
    gain: float
    cosine: float  # of the final, freshly measured matrix
    cosine_history: list[float]
    nmse_history: list[float]
    measurements_history: list[int]
    n_measurements: int
    wall_time_s: float
    seed: int
    backend: dict[str, Any]
    settings: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    # std of one reading of each output, in the equivalent's units (from the final reads; None if one)
    read_noise_std: list[float] | None = None
    read_snr: float | None = None  # rms reading over rms noise of one reading (None: a single read)
    stop: str = "iterations"  # why SPGD ended: 'iterations', 'tol', 'plateau at iteration K' or 'error'
    ceiling: float | None = None  # the best cosine the topology allows this target (None: unknown)
    warning: str | None = None  # set when the result is far below its ceiling or its start
    tiles: list[dict[str, Any]] | None = None  # a tiled layer's per-tile records (calibrate_tiles)

    def problem(self, min_cosine: float | None = None) -> str | None:
        """Why this result must not be installed on a chip, or None when it may: the backend failed,
        the matrix is not finite or all zeros, or the cosine is not above ``min_cosine`` (if given)."""
        if self.error is not None:
            return f"the calibration failed: {self.error}"
        if not (np.isfinite(self.cosine) and np.all(np.isfinite(self.equivalent))):
            return "the calibration produced a non-finite matrix"
        if not np.any(self.equivalent):
            return "the calibration measured an all-zero matrix (is the chip's light on?)"
        if min_cosine is not None and not self.cosine > min_cosine:
            return f"the calibration reached cosine {self.cosine:.4f}, not above the required {min_cosine}"
        return None

    @property
    def nmse(self) -> float:
        return float(1.0 - self.cosine**2)

    def summary(self) -> dict[str, Any]:
        return {
            "cosine": self.cosine,
            "nmse": self.nmse,
            "gain": self.gain,
            "n_measurements": self.n_measurements,
            "iterations": len(self.cosine_history),
            "wall_time_s": self.wall_time_s,
            "error": self.error,
            "stop": self.stop,
            "ceiling": self.ceiling,
            "warning": self.warning,
            **({"tiles": len(self.tiles)} if self.tiles else {}),
        }

    def to_json(self) -> dict[str, Any]:
        """Everything but the two arrays, JSON-ready."""
        return {
            "format": "sb3_photonic_snn.calibration/1",
            "gain": self.gain,
            "cosine": self.cosine,
            "cosine_history": self.cosine_history,
            "nmse_history": self.nmse_history,
            "measurements_history": self.measurements_history,
            "n_measurements": self.n_measurements,
            "wall_time_s": self.wall_time_s,
            "seed": self.seed,
            "backend": self.backend,
            "settings": self.settings,
            "error": self.error,
            "read_noise_std": self.read_noise_std,
            "read_snr": self.read_snr,
            "stop": self.stop,
            "ceiling": self.ceiling,
            "warning": self.warning,
            "tiles": self.tiles,
        }

    @staticmethod
    def from_json(payload: dict[str, Any], voltages: np.ndarray, equivalent: np.ndarray) -> CalibrationResult:
        """Inverse of :meth:`to_json`; raises ValueError on missing or malformed fields."""
        try:
            return CalibrationResult(
                voltages=np.asarray(voltages, dtype=np.float64),
                equivalent=np.asarray(equivalent, dtype=np.float64),
                gain=float(payload["gain"]),
                cosine=float(payload["cosine"]),
                cosine_history=[float(x) for x in payload["cosine_history"]],
                nmse_history=[float(x) for x in payload["nmse_history"]],
                measurements_history=[int(x) for x in payload["measurements_history"]],
                n_measurements=int(payload["n_measurements"]),
                wall_time_s=float(payload["wall_time_s"]),
                seed=int(payload["seed"]),
                backend=dict(payload["backend"]),
                settings=dict(payload.get("settings", {})),
                error=payload.get("error"),
                read_noise_std=_floats_or_none(payload.get("read_noise_std")),
                read_snr=None if payload.get("read_snr") is None else float(payload["read_snr"]),
                stop=str(payload.get("stop", "iterations")),
                ceiling=None if payload.get("ceiling") is None else float(payload["ceiling"]),
                warning=payload.get("warning"),
                tiles=None if payload.get("tiles") is None else [dict(t) for t in payload["tiles"]],
            )
        except (KeyError, ValueError, TypeError) as err:
            raise ValueError(f"malformed calibration record: {err!r}") from err

    def save(self, directory: str | Path) -> Path:
        """The three files in ``directory``, each written whole or not at all (a temporary file, then a
        rename): ``voltages.csv``, ``equivalent.npy``, ``result.json``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        rows = io.StringIO(newline="")
        writer = csv.writer(rows)
        writer.writerow(["control", "voltage_v"])
        writer.writerows((i, repr(float(v))) for i, v in enumerate(self.voltages))
        matrix = io.BytesIO()
        np.save(matrix, np.asarray(self.equivalent, dtype=np.float64), allow_pickle=False)
        payload = json.dumps(self.to_json(), indent=1)  # everything made before any file is touched
        _replace(d / "voltages.csv", rows.getvalue().encode())
        _replace(d / "equivalent.npy", matrix.getvalue())
        _replace(d / "result.json", payload.encode())
        return d

    @staticmethod
    def load(directory: str | Path) -> CalibrationResult:
        d = Path(directory)
        for name in ("voltages.csv", "result.json", "equivalent.npy"):
            if not (d / name).is_file():
                raise FileNotFoundError(f"calibration directory {d} has no {name}")
        try:
            payload = json.loads((d / "result.json").read_text())
            with open(d / "voltages.csv", newline="") as f:
                rows = list(csv.reader(f))[1:]
            voltages = np.array([float(r[1]) for r in rows])
            equivalent = np.load(d / "equivalent.npy", allow_pickle=False)
            return CalibrationResult.from_json(payload, voltages, equivalent)
        except (ValueError, IndexError) as err:
            raise ValueError(f"corrupt calibration files in {d}: {err}") from err


def _replace(path: Path, data: bytes) -> None:
    """``path`` holds ``data`` whole: written beside it, then renamed over it."""
    partial = path.with_name(path.name + ".partial")
    try:
        partial.write_bytes(data)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


def _floats_or_none(values: Any) -> list[float] | None:
    return None if values is None else [float(x) for x in values]
