"""The hardware state inside an SB3 model zip: ``hardware/state.json`` plus ``.npy`` entries, no pickle.

``policy.pth`` always holds the pure software network (the hardware module is swapped out while SB3
writes it), so a file loads in plain SB3 too; these entries put the chip back on top.
"""

from __future__ import annotations

import io
import json
import pathlib
import zipfile
from typing import Any

import numpy as np
import torch as th

from sb3_photonic_snn.calibration import CalibrationResult
from sb3_photonic_snn.mzi_layers import PhaseMZILayer
from sb3_photonic_snn.photonics.backend import PhotonicBackend, describe_backend
from sb3_photonic_snn.photonics.chip import SimulatedChip
from sb3_photonic_snn.photonics.mesh import Topology

PREFIX = "hardware/"
STATE = PREFIX + "state.json"
FORMAT = "sb3_photonic_snn.hardware/1"


def zip_path(path: str | pathlib.Path, for_reading: bool) -> pathlib.Path:
    """The file SB3 writes or reads for ``path`` (it appends .zip when there is no suffix)."""
    p = pathlib.Path(path)
    if for_reading and p.is_file():
        return p
    return p if p.suffix else pathlib.Path(f"{p}.zip")


def _npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    return buf.getvalue()


def write(path: pathlib.Path, state: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    with zipfile.ZipFile(path, "a") as archive:
        archive.writestr(STATE, json.dumps({"format": FORMAT, **state}, indent=1))
        for name, array in arrays.items():
            archive.writestr(f"{PREFIX}{name}.npy", _npy_bytes(array))


def read(path: pathlib.Path) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
    """The hardware state and arrays, or None when the file has none.  Corrupt entries raise a
    ValueError that names the entry."""
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        if STATE not in names:
            return None
        try:
            state = json.loads(archive.read(STATE))
            if state.get("format") != FORMAT:
                raise ValueError(f"unknown format {state.get('format')!r}")
        except (ValueError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: hardware entry '{STATE}' is corrupt: {err}") from err
        arrays = {}
        for name in state.get("arrays", []):
            entry = f"{PREFIX}{name}.npy"
            if entry not in names:
                raise ValueError(f"{path}: hardware entry '{entry}' is missing")
            try:
                arrays[name] = np.load(io.BytesIO(archive.read(entry)), allow_pickle=False)
            except (ValueError, OSError, EOFError) as err:
                raise ValueError(f"{path}: hardware entry '{entry}' is corrupt: {err}") from err
    return state, arrays


def hardware_state(model: Any, layer: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The chip state of ``model`` as JSON plus arrays: its calibration, its backend's description and,
    when ``layer`` (the installed hardware module) is given, the mode and a phase layer's parameters."""
    state: dict[str, Any] = {}
    arrays: dict[str, np.ndarray] = {}
    if model.calibration is not None:
        state["calibration"] = model.calibration.to_json()
        arrays["voltages"] = model.calibration.voltages
        arrays["equivalent"] = model.calibration.equivalent
    if model.backend is not None:
        state["backend"] = describe_backend(model.backend)
    if layer is not None:
        state["mode"] = model.hardware_mode
        if isinstance(layer, PhaseMZILayer):
            state["phase_layer"] = {
                "topology": layer.topology.name,
                "n": layer.topology.n,
                "log_gain": layer.log_gain.item(),
            }
            arrays["phases"] = layer.phases.detach().cpu().numpy()
            arrays["phase_bias"] = layer.bias.detach().cpu().numpy()
    if state:
        state["arrays"] = sorted(arrays)
    return state, arrays


def restore_hardware(
    model: Any, state: dict[str, Any], arrays: dict[str, np.ndarray], backend: PhotonicBackend | None
) -> None:
    """Inverse of :func:`hardware_state`: static and phase modes come back bit for bit; live mode
    rebuilds a ``SimulatedChip`` from its description, or uses ``backend``."""
    if "calibration" in state:
        for name in ("voltages", "equivalent"):
            if name not in arrays:
                raise ValueError(f"hardware entry '{PREFIX}{name}.npy' is missing")
        model.calibration = CalibrationResult.from_json(
            state["calibration"], arrays["voltages"], arrays["equivalent"]
        )
    if backend is not None:
        model.backend = backend
    elif state.get("backend", {}).get("backend") == "SimulatedChip":
        model.backend = SimulatedChip.from_description(state["backend"])
    if model.backend is not None and model.calibration is not None:
        model.backend.set_voltages(model.calibration.voltages)
    mode = state.get("mode")
    if mode is None:
        return
    if mode == "phase":
        meta = state["phase_layer"]
        topo = Topology.build(meta["topology"], int(meta["n"]))
        layer = PhaseMZILayer(topo, arrays["phases"], 1.0, arrays["phase_bias"])
        with th.no_grad():
            layer.log_gain.fill_(float(meta["log_gain"]))
        model.install_hardware(layer)
    elif mode in ("static", "live"):
        model.install_hardware(model.hardware_layer(mode))
    else:
        raise ValueError(f"hardware entry '{STATE}' has unknown mode {mode!r}")
