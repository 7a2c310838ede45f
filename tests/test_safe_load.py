"""``PhotonicSNNTD3.load(path, safe=True)`` unpickles nothing: a crafted zip runs no code on it."""

from __future__ import annotations

import base64
import contextlib
import json
import pathlib
import pickle
import zipfile

import numpy as np
import pytest
import torch as th
from zips import rewrite

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.photonics import SimulatedChip
from sb3_photonic_snn.safe_zip import UnsafeContent

KW = dict(time_steps=2, net_arch=dict(pi=[8, 8], qf=[16, 16]))


class Payload:
    """Unpickling this creates the marker file: the stand-in for any code a crafted file could run."""

    def __init__(self, marker: pathlib.Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


def _craft(src: pathlib.Path, dst: pathlib.Path, marker: pathlib.Path) -> None:
    data = json.loads(zipfile.ZipFile(src).read("data"))
    evil = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    data["observation_space"] = {":type:": "<class 'x'>", ":serialized:": evil}
    rewrite(src, dst, replace={"data": json.dumps(data).encode()})


def test_a_crafted_zip_runs_nothing_on_the_safe_path(tmp_path):
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy",
        "Pendulum-v1",
        learning_starts=50,
        policy_kwargs=KW,
        seed=0,
        train_with_read_noise=True,
    )
    model.learn(60)
    model.map_to_chip(SimulatedChip("paper", 8, "typical", seed=0), install="static", iterations=3)
    model.save(tmp_path / "good.zip")
    marker = tmp_path / "payload-ran"
    _craft(tmp_path / "good.zip", tmp_path / "crafted.zip", marker)
    with contextlib.suppress(Exception):  # SB3's own load unpickles the entry: the payload is real
        PhotonicSNNTD3.load(tmp_path / "crafted.zip")
    assert marker.exists()
    marker.unlink()
    safe = PhotonicSNNTD3.load(tmp_path / "crafted.zip", safe=True)
    assert not marker.exists()
    states = np.random.default_rng(0).uniform(-1, 1, (16, 3)).astype(np.float32)
    np.testing.assert_array_equal(safe.predict(states, True)[0], model.predict(states, True)[0])
    assert safe.hardware_mode == "static" and safe.observation_space == model.observation_space
    np.testing.assert_array_equal(safe.calibration.voltages, model.calibration.voltages)
    assert safe.gamma == model.gamma and safe.batch_size == model.batch_size and safe.num_timesteps == 60
    assert safe.train_with_read_noise  # the static layer comes back with the measured read noise
    assert th.equal(
        safe.spiking_policy.actor.mzi_layer.read_noise, th.tensor(model.calibration.read_noise_std)
    )


def test_the_safe_path_refuses_what_it_cannot_rebuild(tmp_path):
    full = tmp_path / "full.zip"
    PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", seed=0).save(full)
    entry = "sb3_photonic_snn/model.json"
    old = rewrite(full, tmp_path / "old.zip", drop=(entry,))  # as saved before the description existed
    with pytest.raises(UnsafeContent, match="cannot be loaded without pickle"):
        PhotonicSNNTD3.load(old, safe=True)
    with pytest.raises(ValueError, match="file path, env and device only"):
        PhotonicSNNTD3.load(old, safe=True, custom_objects={})
    description = json.loads(zipfile.ZipFile(full).read(entry))
    for name, change in {
        "newer.zip": {"format": "sb3_photonic_snn.model/99"},
        "nopolicy.zip": {"policy": None},
    }.items():
        rewrite(full, tmp_path / name, replace={entry: json.dumps({**description, **change})})
        with pytest.raises(UnsafeContent, match="not a model description this version reads"):
            PhotonicSNNTD3.load(tmp_path / name, safe=True)


def test_the_safe_path_brings_back_hyperparameters_named_classes_and_the_spaces_dtype(tmp_path):
    # policy_kwargs naming an activation and an optimizer class, and a float64 observation space: what
    # the safe path rebuilds must be the model's own (the default classes and dtype would also load)
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    box = env.observation_space
    wide = gym.spaces.Box(box.low.astype(np.float64), box.high.astype(np.float64), dtype=np.float64)
    env = gym.wrappers.TransformObservation(env, lambda o: o.astype(np.float64), wide)
    kwargs = dict(net_arch=dict(pi=[8], qf=[8]), activation_fn=th.nn.Tanh, optimizer_class=th.optim.AdamW)
    hyper = dict(gamma=0.9, tau=0.01, batch_size=32, policy_delay=3)  # none of them SB3's defaults
    model = PhotonicSNNTD3("MlpPolicy", env, learning_starts=10, policy_kwargs=kwargs, seed=0, **hyper)
    model.save(tmp_path / "m.zip")
    back = PhotonicSNNTD3.load(tmp_path / "m.zip", safe=True)
    assert {k: getattr(back, k) for k in hyper} == hyper
    assert back.policy_kwargs["activation_fn"] is th.nn.Tanh
    assert isinstance(back.actor.optimizer, th.optim.AdamW)
    assert back.observation_space == wide and back.observation_space.dtype == np.float64


def test_the_safe_path_rebuilds_float32_spaces_at_their_precision_without_a_warning(tmp_path):
    import warnings

    model = PhotonicSNNTD3("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), seed=0)
    model.save(tmp_path / "m.zip")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when a bound is cast down to the space's dtype
        back = PhotonicSNNTD3.load(tmp_path / "m.zip", safe=True)
    for name in ("observation_space", "action_space"):
        ours, theirs = getattr(back, name), getattr(model, name)
        assert ours == theirs and ours.low.dtype == ours.high.dtype == np.float32


def test_a_cut_zip_says_it_was_cut(tmp_path):
    model = PhotonicSNNTD3("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), seed=0)
    model.save(tmp_path / "m.zip")
    data = (tmp_path / "m.zip").read_bytes()
    (tmp_path / "cut.zip").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="does not end with its zip directory"):
        PhotonicSNNTD3.load(tmp_path / "cut.zip", safe=True)


def test_the_safe_path_keeps_a_schedules_value_at_the_save(tmp_path):
    # a schedule has no JSON form: the safe file keeps its value where training stopped (SB3 calls the
    # schedule with the progress remaining, 1 at the start and 0 at the end)
    model = PhotonicSNNTD3(
        "MlpPolicy", "Pendulum-v1", learning_rate=lambda p: 1e-3 * p, learning_starts=10,
        policy_kwargs=dict(net_arch=[8]), seed=0,
    )  # fmt: skip
    model.learn(40)
    model._current_progress_remaining = 0.25  # as after three quarters of a run
    model.save(tmp_path / "m.zip")
    back = PhotonicSNNTD3.load(tmp_path / "m.zip", safe=True)
    assert back.learning_rate == pytest.approx(2.5e-4)
