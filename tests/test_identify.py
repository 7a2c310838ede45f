"""Calibration of devices the package has no model of (init='identify'): the separable model it
identifies, and the cosine it reaches on six device families that are not MZI meshes (monotone, a dip,
periodic with unknown periods, saturating; with and without crosstalk)."""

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
    # the middle, 4 more levels per control, and one refinement each, which finds the line where the
    # interpolation put it (so the refinement stops there)
    assert model.n_measurements == (1 + 4 * (4 + 1)) * 3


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
    result = calibrate(device, target, init="identify", seed=0, budget=10_000)
    levels, refine, k, n = 9, 8, device.n_controls, device.n_inputs
    identified = result.settings["identification_measurements"]
    # the middle, 8 more levels per control, then 1 to 8 refinements each, n vectors per matrix
    assert (1 + k * levels) * n <= identified <= (1 + k * (levels - 1 + refine)) * n and identified % n == 0
    assert result.cosine >= 0.99 and result.n_measurements <= 10_000
    assert result.n_measurements > result.settings["identification_measurements"]
    # SPGD from random voltages with about the same number of vectors (two matrices per iteration)
    iterations = result.n_measurements // (2 * n)
    baseline = spgd_calibrate(family(), target, init="random", iterations=iterations, seed=0)
    assert baseline.n_measurements >= 0.8 * result.n_measurements and baseline.cosine < result.cosine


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


def test_the_interpolation_of_a_response_is_exact_on_a_parabola_and_third_order_on_a_period():
    from sb3_photonic_snn.calibration.identify import hermite

    x = np.sort(np.random.default_rng(0).uniform(0, 2, 7))
    inside = np.linspace(x[0], x[-1], 301)
    np.testing.assert_allclose(hermite(x, 3 * x**2 - x + 1, inside), 3 * inside**2 - inside + 1, atol=1e-12)
    dense = np.linspace(0, 2, 1001)
    errors = []
    for n in (9, 17):  # cos(pi x): the spacing halves
        points = np.linspace(0, 2, n)
        errors.append(np.abs(hermite(points, np.cos(np.pi * points), dense) - np.cos(np.pi * dense)).max())
    assert errors[1] < errors[0] / 8  # at least third order (piecewise linear: second, a factor 4)


def test_a_value_of_a_response_that_dips_maps_to_the_voltage_nearest_the_middle():
    from sb3_photonic_snn.calibration.identify import SeparableModel

    levels = np.tile(np.arange(5.0), (1, 1))  # a dip: 1 at both ends, -1 at 2 V
    model = SeparableModel(levels, np.array([[1.0, 0.0, -1.0, 0.0, 1.0]]), np.eye(1), np.zeros((1, 1)),
                           np.array([3.0]), 0)  # fmt: skip
    # by hand: 0.5 is reached at 0.5 V and at 3.5 V; the middle here is 3 V
    np.testing.assert_allclose(model.voltages(np.array([0.5])), [3.5])
    np.testing.assert_allclose(model.voltages(np.array([-1.0])), [2.0])
    np.testing.assert_allclose(model.voltages(np.array([2.0])), [4.0])  # clipped to 1: 0 or 4 V, 4 nearer


def test_identification_refines_a_dip_and_stops_at_once_on_a_line():
    line = identify_separable(LinearDevice(), levels=5, refine=6)
    assert line.n_measurements == (1 + 4 * (4 + 1)) * 3  # one refinement each, which the line confirms
    dip = devices.DipBank()
    model = identify_separable(dip, levels=9, refine=8)
    refined = (model.n_measurements / dip.n_inputs - 1) / dip.n_controls - 8
    assert 1 < refined <= 8  # the dips take more points than a line
    coarse = identify_separable(devices.DipBank(), levels=9, refine=0)
    errors = {id(model): [], id(coarse): []}
    for k in range(0, dip.n_controls, 7):  # along each identified direction: one control swept
        for x in np.linspace(0, dip.v_max, 41):
            v = model.mid.copy()
            v[k] = x
            for m in (model, coarse):
                errors[id(m)].append(np.abs(m.matrix(v) - dip.true_matrix(v)).max())
    # measured: 0.084 against 0.129 (the crosstalk, which no separable model holds, is the rest)
    assert np.mean(errors[id(model)]) < 0.75 * np.mean(errors[id(coarse)])


@pytest.mark.heavy
def test_calibrate_identifies_a_device_with_no_model_unless_told_otherwise():
    from sb3_photonic_snn.photonics import SimulatedChip

    device = devices.PeriodicBank()
    target = devices.reachable_target(device, seed=100)
    result = calibrate(device, target, seed=0, budget=10_000)  # no init: nothing known of the device
    assert result.settings["init"] == "identify" and result.n_measurements <= 10_000
    assert result.cosine >= 0.99
    plain = calibrate(devices.PeriodicBank(), target, init="random", iterations=20, seed=0)
    assert plain.settings["init"] == "random"
    chip = SimulatedChip("paper", 4, "ideal")  # a chip with a topology: SPGD as before
    assert calibrate(chip, np.eye(4), iterations=5).settings["init"] == "random"


def test_a_budget_caps_the_vectors_an_identified_calibration_sends():
    device = devices.DipBank()
    target = devices.reachable_target(device, seed=100)
    result = calibrate(device, target, init="identify", seed=0, budget=8_000, reads=4)
    assert result.n_measurements <= 8_000 and result.settings["budget"] == 8_000
