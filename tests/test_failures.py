"""A chip that fails: readings that cannot be used are errors, a failed calibration is never installed,
and a user-written backend is checked against the protocol before any work."""

from __future__ import annotations

import re

import numpy as np
import pytest
from fakes import (
    BadBoundsBackend,
    BrokenReadingsChip,
    ClampingBackend,
    ForgetfulBackend,
    LostAtChip,
    MatrixBackend,
    NaNBackend,
    WrongShapeBackend,
)
from torch import nn

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.calibration import CalibrationFailed, spgd_calibrate
from sb3_photonic_snn.callbacks import HybridFineTuneCallback
from sb3_photonic_snn.photonics import BackendError, SimulatedChip, check_backend
from sb3_photonic_snn.photonics.programming import cosine_similarity

KW = dict(time_steps=2, v_threshold=0.5, net_arch=dict(pi=[8, 8], qf=[16, 16]))


@pytest.mark.parametrize(
    "fault, message",
    [
        ("nan", "non-finite readings"),
        ("inf", "non-finite readings"),
        ("shape", r"shape \(8, 7\), expected \(8, 8\)"),
    ],
)
def test_bad_readings_are_recorded_as_errors(fault, message):
    chip = BrokenReadingsChip(fault, "paper", 8, "ideal")
    result = spgd_calibrate(chip, np.eye(8), iterations=3)
    assert result.error is not None and "ReadingError: the backend returned" in result.error
    assert re.search(message, result.error)
    assert "voltages must be finite" not in result.error
    assert np.isnan(result.cosine) and result.n_measurements == 8  # the first reading already failed
    assert result.problem() is not None


@pytest.mark.parametrize(
    ("preset", "seed", "lost"),
    [
        ("ideal", 0, "after the sweep"),
        ("ideal", 0, "at the final reading"),
        ("typical", 2, "after the sweep"),
    ],
)
def test_a_chip_lost_mid_calibration_keeps_the_best_setting_and_its_reading(preset, seed, lost):
    # the result is the best setting the search saw and that setting's own reading (on the noisy chip of
    # seed 2 the best is one of the sweep's trial points, read once); on an ideal chip that reading is
    # exact, so the kept matrix is what a fresh chip measures at those voltages
    w = np.random.default_rng(seed).normal(size=(4, 4))
    whole, after_sweep = LostAtChip(None, "paper", 4, preset, seed=seed), []
    kwargs = dict(iterations=5, sweeps=1, init="random", seed=seed)
    spgd_calibrate(whole, w, progress=lambda *_: after_sweep.append(whole.calls), **kwargs)
    lost_at = after_sweep[0] + 1 if lost == "after the sweep" else whole.calls
    cut = spgd_calibrate(LostAtChip(lost_at, "paper", 4, preset, seed=seed), w, **kwargs)
    assert cut.stop == "error" and "RuntimeError: the driver lost the chip" in cut.error
    assert cut.cosine >= max(cut.cosine_history)  # the best setting seen, the sweep's trial points included
    assert cut.cosine == pytest.approx(cosine_similarity(cut.equivalent, w), abs=1e-12)
    if preset == "ideal":
        fresh = SimulatedChip("paper", 4, "ideal", seed=seed)
        fresh.set_voltages(cut.voltages)
        exact = cut.gain * np.asarray(fresh.measure(np.eye(4))).T
        np.testing.assert_allclose(cut.equivalent, exact, atol=1e-12)


def test_a_failed_calibration_is_never_installed():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, policy_kwargs=KW, seed=0)
    with pytest.raises(CalibrationFailed, match="non-finite readings") as info:
        model.map_to_chip(BrokenReadingsChip("nan", "paper", 8, "ideal"), install="static", iterations=3)
    assert np.isnan(info.value.result.cosine)
    assert model.calibration is None and model.backend is None and model.hardware_mode is None
    with pytest.raises(CalibrationFailed, match="non-finite readings"):
        model.learn(
            60, callback=HybridFineTuneCallback(BrokenReadingsChip("nan", "paper", 8, "ideal"), iterations=3)
        )
    assert isinstance(model.policy.actor.mzi_layer, nn.Linear) and model.hardware_mode is None


def test_an_all_zero_chip_is_never_installed():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, policy_kwargs=KW, seed=0)
    with pytest.raises(CalibrationFailed, match="all-zero matrix"):
        model.map_to_chip(BrokenReadingsChip("zero", "paper", 8, "ideal"), install="static", iterations=3)
    assert model.hardware_mode is None and model.calibration is None


def test_a_calibration_below_the_threshold_is_refused():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, policy_kwargs=KW, seed=0)
    chip = SimulatedChip("paper", 8, "typical", seed=0)
    with pytest.raises(CalibrationFailed, match=r"reached cosine 0\.\d+, not above the required 0\.999"):
        model.map_to_chip(chip, install="static", iterations=2, min_cosine=0.999)
    assert model.calibration is None and model.hardware_mode is None
    result = model.map_to_chip(chip, install="static", iterations=2)  # no threshold by default
    assert model.calibration is result and model.hardware_mode == "static"


def test_check_backend_accepts_a_protocol_backend_and_leaves_its_voltages():
    backend = MatrixBackend()
    backend.set_voltages(np.full(4, 1.25))
    check_backend(backend)
    np.testing.assert_array_equal(backend.get_voltages(), np.full(4, 1.25))
    check_backend(SimulatedChip("paper", 4, "typical"))


@pytest.mark.parametrize(
    "backend, message",
    [
        (ClampingBackend(), "set_voltages accepted voltages above the upper bound"),
        (ForgetfulBackend(), "get_voltages does not return the voltages just set"),
        (WrongShapeBackend(), r"measure of 4 inputs returned shape \(4, 2\), not \(4, 4\)"),
        (NaNBackend(), "measure returned non-finite readings"),
        (BadBoundsBackend(), "low < high for every control"),
        (object(), "lacks protocol member"),
    ],
)
def test_check_backend_names_what_is_wrong(backend, message):
    with pytest.raises(BackendError, match=message):
        check_backend(backend)


def test_calibration_and_callbacks_check_the_backend_first():
    with pytest.raises(BackendError, match="set_voltages accepted"):
        spgd_calibrate(ClampingBackend(), np.eye(4), iterations=2)
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, policy_kwargs=KW, seed=0)
    with pytest.raises(BackendError, match="set_voltages accepted"):
        model.learn(10, callback=HybridFineTuneCallback(ClampingBackend(8), at_step=5, iterations=2))
    assert model.num_timesteps == 0  # refused before the first step
