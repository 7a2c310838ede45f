"""A pickle-free path through a model zip: ``model.json`` describes what SB3's pickled ``data`` entry
holds (policy, spaces, hyperparameters) in plain JSON, and :func:`load_safe` rebuilds the model from it.

SB3's ``data`` entry keeps spaces, schedules and classes as cloudpickle, so ``PhotonicSNNTD3.load``
runs whatever a crafted file put there.  ``PhotonicSNNTD3.load(path, safe=True)`` never reads ``data``:
it rebuilds the algorithm from ``model.json``, loads the weights with ``torch.load(weights_only=True)``
(SB3's own reader) and the chip state from JSON and ``.npy``.  What JSON cannot name (a custom
features extractor, a learning-rate schedule's shape) is refused on the safe path or replaced by its
present value, as listed in :func:`describe`.
"""

from __future__ import annotations

import json
import pathlib
import zipfile
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.save_util import load_from_zip_file
from torch import nn

from sb3_photonic_snn.policies import uncompiled

ENTRY = "sb3_photonic_snn/model.json"
FORMAT = "sb3_photonic_snn.model/1"
HYPERPARAMETERS = (
    "buffer_size", "learning_starts", "batch_size", "tau", "gamma", "gradient_steps", "policy_delay",
    "target_policy_noise", "target_noise_clip", "optimize_memory_usage", "n_steps", "seed",
)  # fmt: skip
# PhotonicSNNTD3's own constructor flags (beyond SB3's TD3), with their type and default: the class
# takes its defaults from here, the description stores them, the safe load passes them back
MODEL_FLAGS: dict[str, tuple[type, Any]] = {  # the defaults of PhotonicSNNTD3.__init__ (tested)
    "fast": (bool, True),
    "train_with_read_noise": (bool, False),
    "threshold_margin": (float, 0.0),
    "live_reads": (int, 1),
    "chip_digital": (bool, False),
}
CLASSES: dict[str, type] = {  # the classes a safe file may name (activations, optimizers)
    f"{c.__module__}.{c.__qualname__}": c
    for c in (nn.ReLU, nn.Tanh, nn.ELU, nn.LeakyReLU, nn.SiLU, nn.GELU, th.optim.Adam, th.optim.AdamW)
}


class UnsafeContent(ValueError):
    """Something the safe path cannot describe or rebuild without pickle."""


def describe(model: Any) -> dict[str, Any] | None:
    """The JSON description of ``model``, or None when part of it has no JSON form (then only the
    unsafe load can read the file)."""
    policy = uncompiled(model.policy)  # th.compile's wrapper: the policy inside
    alias = next((k for k, v in model.policy_aliases.items() if v is type(policy)), None)
    try:
        return {
            "format": FORMAT,
            "policy": alias,
            "policy_kwargs": _encode(dict(model.policy_kwargs)),
            "observation_space": _space(model.observation_space),
            "action_space": _space(model.action_space),
            "hyperparameters": {k: _encode(getattr(model, k)) for k in HYPERPARAMETERS},
            "learning_rate": float(model.lr_schedule(model._current_progress_remaining)),
            "train_freq": [int(model.train_freq.frequency), model.train_freq.unit.value],
            "num_timesteps": int(model.num_timesteps),
            "env_id": model.env_id,
            **{name: kind(getattr(model, name)) for name, (kind, _) in MODEL_FLAGS.items()},
            "hardware_mode": model.hardware_mode,
        }
    except UnsafeContent:
        return None


def write(path: pathlib.Path, description: dict[str, Any]) -> None:
    with zipfile.ZipFile(path, "a") as archive:
        archive.writestr(ENTRY, json.dumps(description, indent=1))


def described_mode(path: pathlib.Path) -> str | None:
    """The hardware mode the file's JSON description records (None without a readable one)."""
    try:
        with zipfile.ZipFile(path) as archive:
            d = json.loads(archive.read(ENTRY)) if ENTRY in archive.namelist() else {}
    except (OSError, ValueError, zipfile.BadZipFile):
        return None
    mode = d.get("hardware_mode") if isinstance(d, dict) else None
    return mode if isinstance(mode, str) else None


def check_whole(path: pathlib.Path) -> None:
    """A zip cut short can still hold an older, complete directory in its first part (each appended
    entry rewrites the directory): refuse a file that does not end with its directory record (the files
    we write carry no zip comment)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(size - 22, 0))
        if not f.read(4) == b"PK\x05\x06":
            raise zipfile.BadZipFile("the file does not end with its zip directory (truncated?)")


def load_safe(cls: type, path: pathlib.Path, env: Any = None, device: str = "auto") -> Any:
    """The model in ``path`` rebuilt without unpickling anything; the chip state is for the caller."""
    check_whole(path)
    with zipfile.ZipFile(path) as archive:
        if ENTRY not in archive.namelist():
            raise UnsafeContent(f"{path}: no '{ENTRY}' entry, so it cannot be loaded without pickle")
        d = json.loads(archive.read(ENTRY))
    if not isinstance(d, dict) or d.get("format") != FORMAT or d.get("policy") is None:
        raise UnsafeContent(f"{path}: entry '{ENTRY}' is not a model description this version reads")
    _, params, variables = load_from_zip_file(path, device=device, load_data=False)
    hyper = {k: _decode(v) for k, v in d["hyperparameters"].items() if k in HYPERPARAMETERS}
    model = cls(
        d["policy"],
        env=None,
        policy_kwargs=_decode(d["policy_kwargs"]),
        learning_rate=float(d["learning_rate"]),
        train_freq=(int(d["train_freq"][0]), str(d["train_freq"][1])),
        device=device,
        **{name: kind(d.get(name, default)) for name, (kind, default) in MODEL_FLAGS.items()},
        _init_setup_model=False,
        **hyper,
    )
    model.observation_space = _unspace(d["observation_space"])
    model.action_space = _unspace(d["action_space"])
    model.n_envs, model.num_timesteps, model.env_id = 1, int(d["num_timesteps"]), d.get("env_id")
    model._setup_model()
    model.set_parameters(params, exact_match=True, device=device)
    for name, value in (variables or {}).items():
        getattr(model, name).data = value.data  # SB3's pytorch_variables (none for TD3)
    if env is not None:
        model.set_env(env)
    model.hardware_mode = d.get("hardware_mode")
    return model


def _space(space: spaces.Space) -> dict[str, Any]:
    if not isinstance(space, spaces.Box):
        raise UnsafeContent(f"the safe path describes Box spaces only, not {type(space).__name__}")
    return {
        "type": "Box",
        "low": space.low.tolist(),
        "high": space.high.tolist(),
        "dtype": str(space.dtype),
    }


def _unspace(d: dict[str, Any]) -> spaces.Box:
    if d.get("type") != "Box":
        raise UnsafeContent(f"unknown space {d.get('type')!r}")
    dtype = np.dtype(d["dtype"])
    if dtype.kind not in "fiu":
        raise UnsafeContent(f"unsupported space dtype {dtype}")
    low, high = np.array(d["low"], dtype=dtype), np.array(d["high"], dtype=dtype)
    return spaces.Box(low, high, dtype=dtype)


def _encode(value: Any) -> Any:
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, np.integer | np.floating):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _encode(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_encode(v) for v in value]
    if isinstance(value, type):
        name = f"{value.__module__}.{value.__qualname__}"
        if name in CLASSES:
            return {"class": name}
    raise UnsafeContent(f"{value!r} has no JSON form on the safe path")


def _decode(value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {"class"}:
            if value["class"] not in CLASSES:
                raise UnsafeContent(f"class {value['class']!r} is not one the safe path may name")
            return CLASSES[value["class"]]
        return {k: _decode(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v) for v in value]
    return value
