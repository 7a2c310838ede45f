"""Calibration of devices the package has no model of (init='identify'): the separable model it
identifies, and the cosine it reaches on three device families that are not MZI meshes."""

from __future__ import annotations

import devices
import lab_driver
import numpy as np
import pytest
from fakes import LinearDevice

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.calibration import calibrate, identify, identify_separable, spgd_calibrate
from sb3_photonic_snn.photonics import cosine_similarity


def test_the_identified_model_of_a_linear_device_is_its_own():
    device = LinearDevice()
    model = identify_separable(device, levels=5)
    norms = np.linalg.norm(device.a.reshape(4, -1), axis=1)
    for k in range(4):  # direction A_k / |A_k| (sign: rising response), response |A_k| (v - 1)
        np.testing.assert_allclose(model.directions[k], device.a[k].ravel() / norms[k], atol=1e-10)
        np.testing.assert_allclose(model.responses[k], norms[k] * (model.levels[k] - 1.0), atol=1e-10)
    v = np.array([0.3, 1.7, 0.9, 2.0])
    np.testing.assert_allclose(model.matrix(v), device.true_matrix(v), atol=1e-10)
    np.testing.assert_allclose(model.voltages(model.features(v)), v, atol=1e-10)
    assert model.n_measurements == (1 + 4 * 4) * 3  # the middle, then 4 more levels per control


def test_the_identified_model_does_not_depend_on_the_svds_sign_choice(monkeypatch):
    """Each control's response is the first singular pair of its changes, whose sign the SVD picks
    freely: (-u, s, -vt) is the same factorization, and the response's sign convention (rising with the
    voltage) makes the model the same."""
    device = LinearDevice()
    plain = identify_separable(device, levels=5)
    svd = np.linalg.svd
    monkeypatch.setattr(
        identify.np.linalg, "svd", lambda m, **kw: (lambda u, s, vt: (-u, s, -vt))(*svd(m, **kw))
    )
    flipped = identify_separable(LinearDevice(), levels=5)
    monkeypatch.undo()
    np.testing.assert_allclose(flipped.directions, plain.directions, atol=1e-12)
    np.testing.assert_allclose(flipped.responses, plain.responses, atol=1e-12)
    with pytest.raises(ValueError, match=r"levels must be >= 3 \(a response needs a shape\), got 2"):
        identify_separable(device, levels=2)


def test_the_model_start_restarts_search_every_control_independently():
    """A model whose middle (every response 0) reads exactly ``-target``: the worst cosine, and a
    stationary point, so the first start stays there; the best setting has the two responses at
    opposite ends (along the two controls moved together every cosine is negative).  The restarts find
    it: the start's cosine is the maximum of the model over a grid of its box, worked out here."""
    target = np.array([[1.0, -1.0], [0.0, 0.2]])
    levels = np.tile([0.0, 1.0, 2.0], (2, 1))
    responses = np.tile([-3.0, 0.0, 3.0], (2, 1))  # linear, 0 at the middle voltage 1
    model = identify.SeparableModel(levels, responses, np.eye(2, 4), -target, np.ones(2), 0)
    v = identify.model_start(model, target, seed=0)
    grid = np.linspace(0.0, 2.0, 41)
    best = max(cosine_similarity(model.matrix(np.array([a, b])), target) for a in grid for b in grid)
    assert best > 0.97  # c1 = 3, c2 = -3: (2, -2, 0, -0.2) against (1, -1, 0, 0.2)
    assert cosine_similarity(model.matrix(v), target) == pytest.approx(best, abs=1e-6)


def test_identified_newton_steps_stop_once_the_cosine_is_one():
    """On a device that is its own separable model (noise-free, linear), the model start and Newton
    reach the target exactly; the steps end there, before the ``newton`` asked."""
    device = LinearDevice()
    target = device.true_matrix(np.array([0.3, 1.7, 0.9, 1.2]))
    result = calibrate(device, target, init="identify", newton=8, iterations=5, seed=0)
    newton_part = result.cosine_history[: len(result.cosine_history) - 6]  # then SPGD's start and 5 steps
    assert result.cosine == pytest.approx(1.0, abs=1e-9)
    assert 1 <= len(newton_part) < 1 + 8 and newton_part[-1] == pytest.approx(1.0, abs=1e-9)
    # the whole history, the identification's steps included, in both measures
    np.testing.assert_allclose(result.nmse_history, 1 - np.square(result.cosine_history), atol=1e-12)
    with pytest.raises(ValueError, match=r"target has shape \(2, 3\), but the backend computes \(3, 3\)"):
        calibrate(device, np.ones((2, 3)), init="identify")


@pytest.mark.heavy
@pytest.mark.parametrize("family", devices.FAMILIES, ids=lambda f: f.__name__)
def test_a_device_with_no_known_model_reaches_099_in_10000_vectors(family):
    device = family()
    target = devices.reachable_target(device, seed=100)
    result = calibrate(device, target, init="identify", seed=0)
    levels, k, n = 9, device.n_controls, device.n_inputs
    assert result.settings["identification_measurements"] == (1 + k * (levels - 1)) * n
    assert result.cosine >= 0.99 and result.n_measurements <= 10_000
    assert result.n_measurements > result.settings["identification_measurements"]
    baseline = spgd_calibrate(family(), target, init="random", iterations=100, seed=0)  # the same budget
    assert baseline.n_measurements >= 0.3 * result.n_measurements and baseline.cosine < result.cosine


def test_a_model_maps_onto_a_lab_driver_through_an_identified_model():
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy",
        "Pendulum-v1",
        policy_kwargs=dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[8])),
        seed=0,
    )
    result = model.map_to_chip(lab_driver.LabChip(), install="static", init="identify", seed=0)
    assert result.settings["init"] == "identify" and result.cosine > 0.99
    with pytest.raises(ValueError, match=r"use sb3_photonic_snn\.calibration\.calibrate"):
        spgd_calibrate(lab_driver.LabChip(), np.eye(8), init="identify")


def test_the_model_start_moves_a_control_whose_response_saturates_at_the_middle():
    # control 0 gives nothing above its middle (0 is the top of its range): the first start must still
    # lie inside the range, where the fit can move it down; the optimum is W = [-1.5, 1.5], cosine 1
    from sb3_photonic_snn.calibration.identify import SeparableModel, model_start

    levels = np.tile(np.linspace(-1.0, 1.0, 5), (2, 1))
    responses = np.array([[-2.0, -1.0, 0.0, 0.0, 0.0], [-1.0, -0.5, 0.0, 0.5, 1.0]])
    model = SeparableModel(levels, responses, np.eye(2), np.array([[0.5, 0.5]]), np.zeros(2), 0)
    v = model_start(model, np.array([[-1.0, 1.0]]), restarts=1)
    np.testing.assert_allclose(model.features(v), [-2.0, 1.0], atol=1e-3)
