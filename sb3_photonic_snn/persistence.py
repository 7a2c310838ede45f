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
