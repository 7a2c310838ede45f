"""The hardware state inside an SB3 model zip: ``hardware/state.json`` plus ``.npy`` entries, no pickle.

``policy.pth`` always holds the pure software network (the hardware module is swapped out while SB3
writes it), so a file loads in plain SB3 too; these entries put the chip back on top.
"""

from __future__ import annotations

import contextlib
import io
import json
import pathlib
import pickle
import warnings
import zipfile
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_photonic_snn import safe_zip
from sb3_photonic_snn.calibration import CalibrationResult
from sb3_photonic_snn.mzi_layers import (
    HARDWARE_MODES,
    PHASE_LAYERS,
    DigitalSide,
    PhaseMZILayer,
    TiledPhaseLayer,
)
from sb3_photonic_snn.photonics.backend import PhotonicBackend, describe_backend, same_chip
from sb3_photonic_snn.photonics.chip import SimulatedChip
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.photonics.tiles import TiledChip

FILE_ERRORS = (zipfile.BadZipFile, AssertionError, KeyError, EOFError, RuntimeError, pickle.UnpicklingError)
FILE_ERRORS += (json.JSONDecodeError,)


class ModelFileError(ValueError):
    """A model file that cannot be read (truncated, a corrupt entry, an entry missing)."""

    @staticmethod
    def of(path: Any, err: BaseException) -> ModelFileError:
        first = str(err).splitlines()[0] if str(err) else ""
        return ModelFileError(f"{path}: not a readable model zip ({type(err).__name__}: {first})")


PREFIX = "hardware/"
STATE = PREFIX + "state.json"
FORMAT = "sb3_photonic_snn.hardware/1"


def save(model: Any, path: str | pathlib.Path, sb3_save: Callable[[pathlib.Path], None]) -> None:
    """``sb3_save`` (SB3's save) with the software network in the slot, then the chip state and the
    JSON description appended; all into a temporary file that is renamed at the end, so a failure
    (a full disk) never leaves a broken zip under the name."""
    final = zip_path(path, for_reading=False)
    partial = final.with_name(final.name + ".partial")
    spiking = hasattr(model.policy, "set_mzi_layer")
    layer = model.policy.actor.mzi_layer if spiking else None
    try:
        with model.software_path(keep_phase_layer=False) if spiking else contextlib.nullcontext():
            sb3_save(partial)
        installed = model.hardware_mode is not None and layer is not None and not isinstance(layer, nn.Linear)
        state, arrays = hardware_state(model, layer if installed else None)
        if state:
            write(partial, state, arrays)
        description = safe_zip.describe(model)
        if description is not None:
            safe_zip.write(partial, description)
        partial.replace(final)
    finally:
        partial.unlink(missing_ok=True)


def load(
    cls: type,
    path: Any,
    env: Any,
    device: Any,
    args: tuple,
    kwargs: dict[str, Any],
    backend: PhotonicBackend | None,
    safe: bool,
    sb3_load: Callable[..., Any],
) -> Any:
    """``PhotonicSNNTD3.load``: SB3's load (``sb3_load``), or with ``safe`` the JSON description
    (:mod:`~sb3_photonic_snn.safe_zip`), then the chip state of every slot (:func:`attach_hardware`).
    A broken file raises :class:`ModelFileError` naming it."""
    zpath = zip_path(path, for_reading=True) if isinstance(path, str | pathlib.Path) else None
    if zpath is not None and zpath.is_file():
        check_readable(zpath)  # one message for a damaged file, whichever loader
    try:
        if safe:
            if zpath is None or args or kwargs:
                raise ValueError("load(safe=True) takes a file path, env and device only")
            model = safe_zip.load_safe(cls, zpath, env=env, device=device)
        else:
            model = sb3_load(path, env, device, *args, **kwargs)
    except FILE_ERRORS as err:  # SB3 fails on a broken file in many ways: name the file
        raise ModelFileError.of(path, err) from err
    if zpath is not None:
        attach_hardware(model, zpath, backend)
    return model


SB3_ENTRIES = ("data", "policy.pth")  # what every zip SB3 saves holds


def check_readable(path: str | pathlib.Path) -> None:
    """:class:`ModelFileError` unless ``path`` is a whole zip whose entries read back (CRCs checked) and
    that holds SB3's entries: a check before anything is built on the file."""
    try:
        safe_zip.check_whole(pathlib.Path(path))
        with zipfile.ZipFile(path) as archive:
            names, corrupt = set(archive.namelist()), archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as err:
        raise ModelFileError.of(path, err) from err
    missing = [name for name in SB3_ENTRIES if name not in names]
    if missing:
        raise ModelFileError(f"{path}: not a readable model zip (no {' or '.join(missing)} entry)")
    if corrupt is not None:
        raise ModelFileError(f"{path}: not a readable model zip (its entry {corrupt} is corrupt)")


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
            if not isinstance(state, dict):
                raise ValueError(f"expected a JSON object, got {type(state).__name__}")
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


def is_mapped(path: pathlib.Path) -> bool:
    """Whether the model file at ``path`` was saved with a layer mapped and installed on a chip (a
    calibration and a static or live mode: its MZI layer, or another that ``hardware.layers`` maps
    first), as a checkpoint of the fine-tuning stage is."""
    found = read(path)
    if found is None:
        return False
    state = found[0]
    slots = [state, *state.get("layers", [])]
    return any(s.get("calibration") is not None and s.get("mode") in HARDWARE_MODES for s in slots)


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
        if isinstance(layer, PHASE_LAYERS):
            state["phase_layer"] = _phase_arrays(layer, "", arrays)
    if _digital_arrays(model.hardware.mzi, "", arrays):
        state["digital"] = True
    hardware = model.hardware
    kept = {s.index: s for s in [*hardware.mapped(), *hardware.phase_slots()] if not s.is_mzi}
    others = [_slot_state(kept[i], arrays) for i in sorted(kept)]
    if others:
        state["layers"] = others
    if state:
        state["arrays"] = sorted(arrays)
    return state, arrays


def _phase_arrays(layer: nn.Module, prefix: str, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """A phase layer's parameters into ``arrays`` (under ``prefix``); its description back."""
    meta: dict[str, Any] = {"topology": layer.topology.name, "n": layer.topology.n}
    arrays[f"{prefix}phases"] = layer.phases.detach().cpu().numpy()
    arrays[f"{prefix}phase_bias"] = layer.bias.detach().cpu().numpy()
    if isinstance(layer, TiledPhaseLayer):
        meta["tiled_shape"] = list(layer.layout.shape)
        arrays[f"{prefix}phase_log_gains"] = layer.log_gain.detach().cpu().numpy()
    else:
        meta["log_gain"] = layer.log_gain.item()
    return meta


def _phase_layer(
    meta: dict[str, Any], prefix: str, arrays: dict[str, np.ndarray], shape: tuple[int, int]
) -> nn.Module:
    """The phase layer :func:`_phase_arrays` saved for a layer of ``shape`` (out, in), checked against
    it (the arrays' own shapes by the layer's constructor)."""
    topology = Topology.build(meta["topology"], int(meta["n"]))
    phases, bias = arrays[f"{prefix}phases"], arrays[f"{prefix}phase_bias"]
    saved = tuple(int(d) for d in meta.get("tiled_shape", (topology.n, topology.n)))
    if saved != tuple(shape) or np.shape(bias) != (shape[0],):
        raise ValueError(
            f"hardware entry '{PREFIX}{prefix}phases.npy' is for a {saved[0]}x{saved[1]} layer with "
            f"{np.size(bias)} biases, but the actor's layer is {shape[0]}x{shape[1]}"
        )
    if "tiled_shape" in meta:
        return TiledPhaseLayer(topology, saved, phases, arrays[f"{prefix}phase_log_gains"], bias)
    layer = PhaseMZILayer(topology, phases, 1.0, bias)
    with th.no_grad():
        layer.log_gain.fill_(float(meta["log_gain"]))
    return layer


def _slot_state(slot: Any, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """A layer other than the MZI layer on a chip: its calibration and backend (once mapped), its mode
    (static, live, or phase: a phase layer training hardware-aware, saved with its parameters); its
    arrays go into ``arrays`` under the layer's name."""
    name, layer = slot.name, slot.module()
    entry: dict[str, Any] = {"layer": slot.index, "calibration": None, "backend": None}
    if slot.calibration is not None:
        arrays[f"{name}_voltages"], arrays[f"{name}_equivalent"] = (
            slot.calibration.voltages,
            slot.calibration.equivalent,
        )
        entry["calibration"] = slot.calibration.to_json()
        entry["backend"] = describe_backend(slot.backend) if slot.backend is not None else None
    entry["mode"] = slot.mode if slot.mode in HARDWARE_MODES else None
    if isinstance(layer, PHASE_LAYERS):
        entry["mode"], entry["phase_layer"] = "phase", _phase_arrays(layer, f"{name}_", arrays)
    entry["digital"] = _digital_arrays(slot, f"{name}_", arrays)
    return entry


_DIGITAL = ("digital_gain", "digital_bias", "digital_target_gain", "digital_target_bias")


def _digital_arrays(slot: Any, prefix: str, arrays: dict[str, np.ndarray]) -> bool:
    """A slot's digital sides (the actor's and the target's gain and bias) into ``arrays``; whether it
    has them."""
    if slot.digital is None:
        return False
    actor, target = (side.arrays() for side in slot.digital)
    for name, array in zip(_DIGITAL, (*actor, *target), strict=True):
        arrays[prefix + name] = array
    return True


def _restore_digital(slot: Any, prefix: str, arrays: dict[str, np.ndarray], saved: bool) -> None:
    """The digital sides :func:`_digital_arrays` saved, checked (present, finite, one per output), back
    on the slot; none when the file has none."""
    if not saved:
        slot.set_digital(None)
        return
    outputs = slot.actor.layer_shape(slot.index)[0]
    for name in _DIGITAL:
        entry, array = f"{PREFIX}{prefix}{name}.npy", arrays.get(prefix + name)
        if array is None:
            raise ValueError(f"hardware entry '{entry}' is missing")
        if array.shape != (outputs,) or not np.issubdtype(array.dtype, np.floating):
            raise ValueError(f"hardware entry '{entry}' must hold {outputs} real numbers (one per output)")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"hardware entry '{entry}' must hold finite real numbers")
    found = [arrays[prefix + name] for name in _DIGITAL]
    device = slot.model.device
    slot.set_digital((DigitalSide(*found[:2]).to(device), DigitalSide(*found[2:]).to(device)))


def _check_arrays(arrays: dict[str, np.ndarray], shape: tuple[int, int], prefix: str = "") -> None:
    """The calibration's arrays: present, numeric, finite, and of the layer's shape (``prefix``: the
    layer's name and ``_`` for a layer other than the MZI layer)."""
    arrays = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
    for name in ("voltages", "equivalent"):
        entry = f"{PREFIX}{prefix}{name}.npy"
        if name not in arrays:
            raise ValueError(f"hardware entry '{entry}' is missing")
        array = arrays[name]
        if not np.issubdtype(array.dtype, np.floating) or not np.all(np.isfinite(array)):
            raise ValueError(f"hardware entry '{entry}' must hold finite real numbers")
    if arrays["equivalent"].shape != shape:
        raise ValueError(
            f"hardware entry '{PREFIX}{prefix}equivalent.npy' has shape {arrays['equivalent'].shape}, "
            f"but the model's {prefix[:-1] or 'MZI'} layer is {shape} (out, in)"
        )
    if arrays["voltages"].ndim != 1:
        raise ValueError(
            f"hardware entry '{PREFIX}{prefix}voltages.npy' must be one voltage per control (1-D)"
        )


def attach_hardware(model: Any, path: pathlib.Path, backend: PhotonicBackend | None) -> None:
    """After SB3's load: the chip state from ``path``, or a clear error when it is missing or corrupt;
    errors name the file and the entry."""
    found = read(path)
    # the mode the file was saved in: an older zip's pickled data has it, every zip's description too
    mode = model.__dict__.pop("hardware_mode", None) or model.hardware_mode or safe_zip.described_mode(path)
    model.hardware_mode = None
    model.calibration, model.backend = None, None
    model.hardware.forget()
    if found is None:
        if mode is not None:
            raise ValueError(f"{path}: hardware entry '{STATE}' is missing (mode was {mode!r})")
        return
    try:
        restore_hardware(model, *found, backend)
    except KeyError as err:
        raise ValueError(f"{path}: hardware entry '{STATE}' lacks {err}") from err
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err


def _check_reattached(model: Any, saved: dict[str, Any], backend: PhotonicBackend) -> None:
    """Refuse a backend whose sizes do not fit the saved calibration; warn when its description (class,
    serial, topology, preset, seed) differs from the chip the model was saved on."""
    cal = model.calibration
    if cal is not None:
        want = (*cal.equivalent.shape, len(cal.voltages))
        have = (backend.n_outputs, backend.n_inputs, backend.n_controls)
        if tuple(want) != tuple(have):
            raise ValueError(
                f"the backend has (n_outputs, n_inputs, n_controls) = {have}, but the model was calibrated "
                f"on a chip with {want}: it is not the chip the model was mapped on"
            )
    differences = same_chip(saved, backend)
    if differences:
        warnings.warn(
            "the backend passed to load differs from the chip the model was saved on ("
            + "; ".join(differences)
            + "): the saved voltages may not realize the saved matrix on it; map again if in doubt",
            UserWarning,
            stacklevel=5,
        )


def _rebuilt(saved: dict[str, Any], mode: str | None) -> tuple[PhotonicBackend | None, str | None]:
    """The backend a description names, when load can build it (a ``SimulatedChip``, or tiles of them),
    with the mode it can run in; a driver's chip comes back as None (and live as static), with a
    warning."""
    if saved.get("backend") == "SimulatedChip":
        return SimulatedChip.from_description(saved), mode
    if saved.get("backend") == "TiledChip" and all(
        c.get("backend") == "SimulatedChip" for c in saved["chips"]
    ):
        return TiledChip.from_description(saved, SimulatedChip.from_description), mode
    if saved:
        then = " in static mode (the saved hardware-equivalent matrix)" if mode == "live" else ""
        warnings.warn(
            f"the model was saved on a {saved.get('backend', 'custom')!r} backend, which load cannot "
            f"rebuild: it comes back without its chip{then}; pass backend= to reattach it",
            UserWarning,
            stacklevel=5,
        )
        return None, "static" if mode == "live" else mode
    return None, mode


def _restore_slot(model: Any, entry: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """One layer other than the MZI layer back on its chip (see :func:`_slot_state`)."""
    slot = model.hardware.slot(int(entry["layer"]))
    name = slot.name
    if entry.get("calibration") is not None:
        _check_arrays(arrays, slot.actor.layer_shape(slot.index), f"{name}_")
        slot.calibration = CalibrationResult.from_json(
            entry["calibration"], arrays[f"{name}_voltages"], arrays[f"{name}_equivalent"]
        )
    slot.backend, mode = _rebuilt(dict(entry.get("backend") or {}), entry.get("mode"))
    _restore_digital(slot, f"{name}_", arrays, bool(entry.get("digital")))
    if slot.backend is not None and slot.calibration is not None:
        slot.backend.set_voltages(slot.calibration.voltages)
    if mode in HARDWARE_MODES:
        slot.install(slot.build(mode))
    elif mode == "phase":
        shape = slot.actor.layer_shape(slot.index)
        slot.install(_phase_layer(entry["phase_layer"], f"{name}_", arrays, shape))
    elif mode is not None:
        raise ValueError(f"hardware entry '{STATE}' has unknown mode {mode!r} for {name}")


def restore_hardware(
    model: Any, state: dict[str, Any], arrays: dict[str, np.ndarray], backend: PhotonicBackend | None
) -> None:
    """Inverse of :func:`hardware_state`: static and phase modes come back bit for bit; live mode
    rebuilds a ``SimulatedChip`` from its description, or uses ``backend``."""
    if "calibration" in state:
        _check_arrays(arrays, model.policy.actor.mzi_shape)
        model.calibration = CalibrationResult.from_json(
            state["calibration"], arrays["voltages"], arrays["equivalent"]
        )
    saved = dict(state.get("backend") or {})
    mode = state.get("mode")
    if backend is not None:
        _check_reattached(model, saved, backend)
        model.backend = backend
    else:
        model.backend, mode = _rebuilt(saved, mode)
    if model.backend is not None and model.calibration is not None:
        try:
            model.backend.set_voltages(model.calibration.voltages)
        except ValueError as err:
            raise ValueError(f"hardware entry '{PREFIX}voltages.npy' does not fit the chip: {err}") from err
    _restore_digital(model.hardware.mzi, "", arrays, bool(state.get("digital")))
    for entry in state.get("layers", []):
        _restore_slot(model, entry, arrays)
    if mode is None:
        return
    if mode == "phase":
        shape = model.policy.actor.mzi_shape
        model.install_hardware(_phase_layer(state["phase_layer"], "", arrays, shape))
    elif mode in HARDWARE_MODES:
        model.install_hardware(model.hardware_layer(mode))
    else:
        raise ValueError(f"hardware entry '{STATE}' has unknown mode {mode!r}")
