"""SPGD calibration: works through the protocol alone, converges, saves without pickle, fails clearly."""

import csv
import itertools
import json
import math
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch as th
from fakes import (
    BrokenReadingsChip,
    DescribedBackend,
    LoggingRangeBackend,
    LostAtChip,
    NoisyBackend,
    OneKnobBackend,
    ProtocolOnlyDriver,
    RaisedFloorChip,
    RangeBackend,
    RecordingBackend,
    RecordingChip,
    TinyBackend,
)

from sb3_photonic_snn.calibration import CalibrationResult, Characterization, spgd_calibrate
from sb3_photonic_snn.calibration.meter import PERIOD, Coordinates, Meter, hadamard_inputs
from sb3_photonic_snn.calibration.phases import DAMPINGS
from sb3_photonic_snn.calibration.settings import CalibrationSettings
from sb3_photonic_snn.photonics import ChipConfig, SimulatedChip, cosine_similarity, expressivity_ceiling
from sb3_photonic_snn.photonics.mesh import Topology


def test_spgd_works_with_any_conforming_backend():
    backend = TinyBackend()
    target = backend.matrix(np.array([0.4, 1.0, 2.0, 0.7]))
    result = spgd_calibrate(backend, target, iterations=400, init="random", seed=1)
    assert result.cosine > 0.99  # the toy has near-equivalent local optima (sign flips)
    assert result.cosine_history[-1] > result.cosine_history[0]
    # every call of the search reads the 3 unit inputs; the 16 final readings (the equivalent) read the
    # 4 Hadamard inputs of 3 columns
    assert result.n_measurements == (backend.calls - 16) * 3 + 16 * 4
    start = np.array([0.4, 1.0, 2.0, 0.7]) + 0.4  # explicit voltages near the answer
    near = spgd_calibrate(backend, target, iterations=400, init=start, gain=0.05, seed=1)
    assert near.cosine > 0.998 and near.settings["init"] == "explicit"
    assert result.backend["backend"] == "TinyBackend"
    np.testing.assert_allclose(
        result.equivalent, result.gain * backend.matrix(result.voltages).T.T, atol=1e-12
    )
    assert cosine_similarity(result.equivalent, target) == pytest.approx(result.cosine)


def test_backend_failure_keeps_best_result():
    backend = TinyBackend(fail_after=60)
    target = backend.matrix(np.array([0.4, 1.0, 2.0, 0.7]))
    result = spgd_calibrate(backend, target, iterations=400, init="random", seed=1)
    assert result.error is not None and "driver lost the chip" in result.error
    assert len(result.cosine_history) < 400
    assert np.isfinite(result.cosine) and result.cosine >= max(result.cosine_history[:1])
    assert result.voltages.shape == (4,)


def test_the_result_describes_the_backend_after_the_run_or_as_it_was_if_it_is_lost():
    target = TinyBackend().matrix(np.array([0.4, 1.0, 2.0, 0.7]))
    live = DescribedBackend()
    done = spgd_calibrate(live, target, iterations=3, init="random", seed=1)
    assert done.backend == {"backend": "DescribedBackend", "calls": live.calls}  # its state at the end
    lost = DescribedBackend(fail_after=20)
    failed = spgd_calibrate(lost, target, iterations=30, init="random", seed=1)
    assert "driver lost the chip" in failed.error
    assert failed.backend["backend"] == "DescribedBackend" and failed.backend["calls"] < 20  # at the start


def test_tol_ends_the_search_at_the_first_iteration_whose_best_reading_is_within_it():
    target = TinyBackend().matrix(np.array([0.4, 1.0, 2.0, 0.7]))
    # the loss 1 - cos is under 2 for any reading but the exact opposite: the first check stops the run
    result = spgd_calibrate(TinyBackend(), target, iterations=50, init="random", tol=2.0, seed=1)
    assert result.stop == "tol" and len(result.cosine_history) == 2  # the start, one iteration
    assert spgd_calibrate(TinyBackend(), target, iterations=5, init="random", seed=1).stop == "iterations"


def test_a_model_start_refuses_a_topology_or_a_table_that_does_not_fit_the_chip():
    chip = SimulatedChip("paper", 4, "typical", seed=0)
    w = np.random.default_rng(0).normal(size=(4, 4))
    n, svd = chip.n_controls, Topology.build("svd", 4)
    with pytest.raises(ValueError, match=rf"topology has {svd.n_controls} controls, backend has {n}"):
        spgd_calibrate(chip, w, iterations=1, init="model", topology=svd, newton=0)
    for table in (np.zeros(n - 1), np.full(n, np.nan)):
        with pytest.raises(ValueError, match=rf"offsets must be a finite array of {n} phases"):
            spgd_calibrate(chip, w, iterations=1, init="model", offsets=table)
    with pytest.raises(
        ValueError,
        match=r"^newton steps need the chip's topology \(pass topology=, or a backend that has one\)$",
    ):
        spgd_calibrate(TinyBackend(), np.eye(3), iterations=1, init=np.ones(4), newton=2)


@pytest.mark.heavy
def test_model_init_is_exact_on_an_ideal_chip_and_improves_paper_spgd():
    w = np.random.default_rng(0).normal(size=(6, 6))
    svd = spgd_calibrate(SimulatedChip("svd", 6, "ideal"), w, iterations=1, init="model", sweeps=0)
    assert svd.cosine > 0.999999
    np.testing.assert_allclose(svd.equivalent, w, atol=1e-8)
    chip = SimulatedChip("paper", 6, ChipConfig(detector_noise=0.002, crosstalk=0.01))
    rand = spgd_calibrate(chip, w, iterations=150, init="random", seed=0)
    model = spgd_calibrate(chip, w, iterations=150, init="model", seed=0)
    assert model.cosine > rand.cosine


def test_sweeps_improve_a_typical_chip_and_offsets_table_helps():
    chip = SimulatedChip("svd", 6, "typical", seed=3)
    w = np.random.default_rng(1).normal(size=(6, 6))
    blind = spgd_calibrate(chip, w, iterations=1, init="model", sweeps=0)
    swept = spgd_calibrate(chip, w, iterations=1, init="model", sweeps=2)
    assert swept.cosine > blind.cosine + 0.2
    assert swept.n_measurements > 2 * chip.n_controls * 5 * 6  # every sweep probe is counted
    known = spgd_calibrate(chip, w, iterations=1, init="model", sweeps=0, offsets=chip.offsets)
    assert known.cosine > 0.95


def test_data_probe_and_nmse_objective():
    chip = SimulatedChip("svd", 4, "ideal")
    w = np.random.default_rng(2).normal(size=(4, 4))
    spikes = (np.random.default_rng(3).random((32, 4)) < 0.4).astype(float)
    result = spgd_calibrate(
        chip, w, iterations=50, probe="data", probe_inputs=spikes, objective="nmse", init="model"
    )
    assert result.cosine > 0.999
    assert result.n_measurements % 32 == 0


def test_save_load_round_trip_without_pickle(tmp_path):
    backend = TinyBackend()
    target = backend.matrix(np.array([0.4, 1.0, 2.0, 0.7]))
    result = spgd_calibrate(backend, target, iterations=20, init="random")
    d = result.save(tmp_path / "cal")
    assert sorted(p.name for p in d.iterdir()) == ["equivalent.npy", "result.json", "voltages.csv"]
    payload = json.loads((d / "result.json").read_text())  # plain JSON: the figures a reader needs
    assert payload["cosine"] == result.cosine and payload["n_measurements"] == result.n_measurements
    assert payload["cosine_history"] == result.cosine_history and payload["gain"] == result.gain
    with open(d / "voltages.csv", newline="") as f:  # one row per control, in order, exact reprs
        rows = list(csv.reader(f))
    assert rows[0] == ["control", "voltage_v"] and [int(r[0]) for r in rows[1:]] == [0, 1, 2, 3]
    assert [float(r[1]) for r in rows[1:]] == result.voltages.tolist()
    np.testing.assert_array_equal(np.load(d / "equivalent.npy", allow_pickle=False), result.equivalent)
    loaded = CalibrationResult.load(d)
    assert payload["read_noise_std"] == result.read_noise_std == loaded.read_noise_std
    assert payload["read_snr"] == result.read_snr == loaded.read_snr > 0
    assert len(result.read_noise_std) == 3  # 16 reads by default: one std per output
    np.testing.assert_array_equal(loaded.voltages, result.voltages)
    np.testing.assert_array_equal(loaded.equivalent, result.equivalent)
    assert loaded.cosine_history == result.cosine_history and loaded.backend == result.backend
    (d / "result.json").write_text("{}")
    with pytest.raises(ValueError, match="corrupt"):
        CalibrationResult.load(d)
    for name in ("voltages.csv", "result.json", "equivalent.npy"):
        part = result.save(tmp_path / f"without_{name}")
        (part / name).unlink()
        with pytest.raises(FileNotFoundError, match=rf"calibration directory .* has no {name}"):
            CalibrationResult.load(part)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(target=np.ones((3, 4))), "shape"),
        (dict(target=np.full((3, 3), np.nan)), "^target has non-finite entries$"),
        (dict(target=np.zeros((3, 3))), "^target is all zeros: nothing to map$"),
        (dict(iterations=0), "iterations"),
        (dict(probe="laser"), "probe"),
        (dict(probe="data"), r"^probe='data' needs probe_inputs, the layer's real inputs \(k, n_inputs\)$"),
        (dict(init="zeros"), "init"),
        (
            dict(init="model"),
            r"^init='model' needs the chip's topology and phase law \(pass topology= and phase_law=\)$",
        ),
        (dict(objective="l1"), "objective"),
        (dict(delta=-1.0), "delta"),
        (dict(gain=0.0), r"delta and gain must be finite and > 0, got delta=0.05, gain=0.0"),
        (dict(delta=math.inf), "delta and gain must be finite and > 0"),
        # the range scaled to 4 pi: a perturbation of 2 pi either way spans it all
        (dict(delta=2 * math.pi), r"perturbation delta=6.28\d* does not fit inside the control range"),
        (dict(sweeps=-1), r"sweeps must be an int >= 0, got -1"),
        (dict(sweeps=1.0), r"sweeps must be an int >= 0, got 1.0"),
        (dict(sweep_points=4), r"sweep_points must be an int >= 5 \(two harmonics\), got 4"),
        (dict(tol=0.0), r"tol must be None or a finite number > 0, got 0.0"),
        (dict(seed=1.5), r"seed must be an int, got 1.5"),
        (dict(reads=0), r"reads must be an int >= 1, got 0"),
        (dict(newton_reads=0), r"newton_reads must be an int >= 1, got 0"),
        (dict(characterize_reads=0), r"characterize_reads must be an int >= 1, got 0"),
        (dict(turn_inputs=1), r"turn_inputs must be None or an int >= 2, got 1"),
        (dict(plateau=0), r"plateau must be None or an int >= 1 \(iterations\), got 0"),
        (dict(plateau_tol=-1e-9), r"plateau_tol must be a finite number >= 0, got -1e-09"),
        (dict(plateau_tol=math.inf), r"plateau_tol must be a finite number >= 0, got inf"),
        (dict(flag_below=1.01), r"flag_below must be a number in \[0, 1\], got 1.01"),
        (dict(flag_below=-0.01), r"flag_below must be a number in \[0, 1\], got -0.01"),
        (dict(optimizer="sgd"), r"unknown optimizer 'sgd'; choose 'adam' or 'decay'"),
        (dict(newton=-1), r"newton must be an int >= 0, got -1"),
        (
            dict(init="random", newton=2),
            r"^newton steps need a programmed start: init='model' or explicit voltages$",
        ),
        (dict(offsets="table"), r"offsets must be an array or 'characterize', got 'table'"),
        (dict(init="random", offsets="characterize"), r"^offsets='characterize' needs init='model'$"),
        (
            dict(init="random", offsets=Characterization(np.zeros(4), 0, 0.0)),
            r"^a characterization is of no use to init='random'; use init='model'$",
        ),
        (dict(probe="data", probe_inputs=np.ones((5, 2))), r"probe_inputs must be a finite \(k, 3\) array"),
        (dict(probe="data", probe_inputs=np.full((5, 3), np.nan)), r"probe_inputs must be a finite \(k, 3\)"),
        (dict(init=np.zeros(3)), r"explicit init needs 4 voltages, got \(3,\)"),
    ],
)
def test_bad_input_raises_value_error(kwargs, match):
    args = dict(target=np.eye(3), iterations=5)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        spgd_calibrate(TinyBackend(), **args)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(sweeps=0),
        dict(delta=1.9 * math.pi),  # under the bound: 2 delta inside the 4 pi span
        dict(sweep_points=5, sweeps=1),
        dict(tol=1e-300),
        dict(seed=np.int64(3)),
        dict(reads=1),
        dict(plateau=1),
        dict(plateau_tol=0.0, plateau=2),
        dict(flag_below=0.0),
        dict(flag_below=1.0),
        dict(optimizer="decay"),
        dict(newton=0),
    ],
    ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()),
)
def test_the_edges_of_each_settings_domain_are_accepted(kwargs):
    """Each refusal above stops at its bound: the bound itself runs, and is the setting recorded."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # flag_below=1 flags any result under its reference
        result = spgd_calibrate(TinyBackend(), np.eye(3), iterations=2, init="random", **kwargs)
    for key, value in kwargs.items():
        assert result.settings[key] == value


@pytest.mark.slow
def test_calibrate_cli(tmp_path):
    weights = tmp_path / "W.npy"
    np.save(weights, np.random.default_rng(0).normal(size=(4, 4)))
    out = tmp_path / "cal"
    cmd = [
        sys.executable,
        "-m",
        "sb3_photonic_snn.calibrate",
        "--weights",
        str(weights),
        "--topology",
        "svd",
        "--preset",
        "typical",
        "--out",
        str(out),
        "--iterations",
        "30",
        "--init",
        "model",
        "--seed",
        "1",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "cosine similarity" in done.stdout
    # stderr is a pipe, not a terminal: a line per tenth of the work instead of a bar's redraws
    lines = [line for line in done.stderr.splitlines() if line.startswith("calibrating: ")]
    assert (
        "\r" not in done.stderr and 1 <= len(lines) <= 11 and re.match(r"calibrating: (\d+)/\1 it", lines[-1])
    )
    for name in ("voltages.csv", "result.json", "equivalent.npy", "similarity.png"):
        assert (out / name).stat().st_size > 0
    payload = json.loads((out / "result.json").read_text())
    assert np.isfinite(payload["cosine"]) and payload["backend"]["preset"] == "typical"
    bad = subprocess.run([*cmd[:4], str(tmp_path / "missing.npy"), *cmd[5:]], capture_output=True, text=True)
    assert bad.returncode == 2 and "not found" in bad.stderr and "Traceback" not in bad.stderr
    # an offset table (here the simulated chip's own, as a lab's characterization would give) switches
    # on the Newton steps
    table = tmp_path / "offsets.npy"
    np.save(table, SimulatedChip("svd", 4, "typical", seed=0).offsets)
    known = subprocess.run([*cmd, "--offsets", str(table)], capture_output=True, text=True, timeout=120)
    assert known.returncode == 0, known.stderr
    payload = json.loads((out / "result.json").read_text())
    assert payload["settings"]["newton"] == 8 and payload["cosine"] > 0.98


@pytest.mark.slow
def test_cli_characterizes_and_saves_the_table_for_the_next_run(tmp_path):
    weights = tmp_path / "w.npy"
    w = np.random.default_rng(1).normal(size=(4, 4))
    np.save(weights, w)
    out = tmp_path / "cal"
    cmd = [sys.executable, "-m", "sb3_photonic_snn.calibrate", "--weights", str(weights)]
    cmd += ["--topology", "paper", "--out", str(out), "--iterations", "5", "--seed", "2"]
    done = subprocess.run([*cmd, "--offsets", "characterize"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "characterizing" in done.stderr  # its own progress bar, before the calibration's
    payload = json.loads((out / "result.json").read_text())
    # attenuators in 2 groups of non-neighbours (3 settings each), the base (twice), one setting per column
    assert payload["settings"]["characterization_measurements"] == (2 * 3 + 2 + 5) * 4
    table = np.load(out / "offsets.npy")
    assert table.shape == (SimulatedChip("paper", 4).n_controls,) and np.all(np.isfinite(table))
    first = payload["cosine"]
    again = subprocess.run([*cmd, "--offsets", str(out / "offsets.npy")], capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    payload = json.loads((out / "result.json").read_text())
    assert payload["settings"]["characterization_measurements"] == 0
    assert payload["cosine"] > 0.98 * expressivity_ceiling(
        w, "paper"
    ) and first > 0.98 * expressivity_ceiling(w, "paper")
    bad = subprocess.run(
        [*cmd, "--offsets", "characterize", "--init", "random"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "--init model" in bad.stderr


def test_newton_steps_from_an_offset_table_beat_spgd_alone():
    chip = SimulatedChip("svd", 6, "typical", seed=4)
    w = np.random.default_rng(2).normal(size=(6, 6))
    table = chip.offsets + np.random.default_rng(0).normal(0, 0.05, chip.n_controls)
    plain = spgd_calibrate(chip, w, iterations=20, init="model", offsets=table, newton=0, seed=0)
    newton = spgd_calibrate(chip, w, iterations=20, init="model", offsets=table, newton=6, seed=0)
    assert newton.settings["newton"] == 6
    assert newton.cosine > max(plain.cosine, 0.99)
    # each step costs its tried settings (full and half length at every damping), and every one is
    # counted; the steps end at the first that does not improve (the next would repeat it from the same
    # reading)
    steps = newton.cosine_history[1 : 1 + len(newton.cosine_history) - len(plain.cosine_history)]
    tries = 2 * len(DAMPINGS)
    assert 1 <= len(steps) <= 6 and newton.n_measurements == plain.n_measurements + len(steps) * tries * 6
    assert all(b > a for a, b in itertools.pairwise(steps[:-1]))
    if len(steps) < 6:
        assert steps[-1] == steps[-2]  # the step that did not improve, and then no more
    with pytest.raises(ValueError, match="newton"):
        spgd_calibrate(chip, w, iterations=5, init="random", newton=2)


def test_a_newton_step_near_the_answer_of_an_ideal_chip_removes_almost_all_the_error():
    """Gauss-Newton converges quadratically where the model is the chip: from voltages 0.05 V (rms) off
    the exact setting of an ideal svd chip, one full step takes 1 - cos from about 2e-3 to under 1 % of
    it (a step of the wrong length, twice or half, would leave about all or a quarter of it)."""
    chip = SimulatedChip("svd", 4, "ideal")
    w = np.random.default_rng(0).normal(size=(4, 4))
    exact = spgd_calibrate(chip, w, init="model", sweeps=0, newton=0, iterations=1)
    start = exact.voltages + np.random.default_rng(1).normal(0, 0.05, chip.n_controls)
    table = Characterization(np.zeros(chip.n_controls), 0, 0.0)  # the ideal chip's offsets: none
    result = spgd_calibrate(chip, w, init=start, offsets=table, newton=1, iterations=1)
    before, after = (1.0 - c for c in result.cosine_history[:2])
    assert before > 1e-3 and after < 0.01 * before


@pytest.mark.heavy
def test_characterized_model_start_reaches_099_on_a_typical_svd_chip():
    chip = SimulatedChip("svd", 6, "typical", seed=5)
    w = np.random.default_rng(3).normal(size=(6, 6))
    result = spgd_calibrate(chip, w, iterations=1, init="model", offsets="characterize", seed=0)
    spent = result.settings["characterization_measurements"]
    # 3 settings per attenuator, the base (twice) and the split base, one turn per MZI (svd's default)
    assert spent == (6 * 3 + 3 + 2 * 15) * 6
    assert result.n_measurements > spent and result.settings["newton"] == 8
    assert result.cosine > 0.99
    with pytest.raises(ValueError, match="init='model'"):
        spgd_calibrate(chip, w, init="random", offsets="characterize")


@pytest.mark.heavy
@pytest.mark.parametrize("n", [5, 6])  # odd N: the sign of the unseen column matters (even N: it does not)
def test_characterized_model_start_reaches_098_of_the_ceiling_on_a_typical_paper_chip(n):
    chip = SimulatedChip("paper", n, "typical", seed=1 if n == 5 else 5)
    w = np.random.default_rng(1 if n == 5 else 3).normal(size=(n, n))
    result = spgd_calibrate(chip, w, iterations=1, init="model", offsets="characterize", seed=1)
    spent = result.settings["characterization_measurements"]
    # 3 settings per group of non-neighbouring attenuators (2), the base (twice), one per column (n + 1)
    assert spent == (2 * 3 + 2 + n + 1) * n
    assert result.n_measurements > spent and result.settings["newton"] == 8
    assert result.cosine > 0.98 * expressivity_ceiling(w, "paper")
    blind = spgd_calibrate(chip, w, iterations=1, init="model", sweeps=0, seed=0)
    assert blind.cosine < 0.9 * result.cosine  # without the table the model start is far off


@pytest.mark.heavy
def test_the_smallest_paper_chip_is_characterized_as_the_larger_ones():
    """N = 2: the mesh has three columns, and the sign of the unseen column is chosen from both of the
    columns before the last, as at every N.  The characterized model start, with no Newton step, lands
    within 0.1 % of the ceiling (1 at N = 2) on each of eight typical chips."""
    for seed in range(8):
        chip = SimulatedChip("paper", 2, "typical", seed=seed)
        w = np.random.default_rng(seed).normal(size=(2, 2))
        result = spgd_calibrate(chip, w, iterations=1, init="model", offsets="characterize", newton=0, seed=1)
        assert result.cosine > 0.999 * expressivity_ceiling(w, "paper")


@pytest.mark.parametrize("topology", [pytest.param("svd", marks=pytest.mark.heavy), "paper"])
def test_characterization_uses_only_the_protocol(topology):
    from sb3_photonic_snn.calibration import characterize_offsets

    chip = SimulatedChip(topology, 4, "typical", seed=1)

    # only the protocol, plus the two datasheet extras
    found = characterize_offsets(ProtocolOnlyDriver(chip))
    # svd: each attenuator alone (3 settings each), two bases (the first read twice), one turn per MZI (6
    # per mesh); paper: the attenuators in 2 groups of non-neighbours, the base twice, 5 columns
    settings = 4 * 3 + 3 + 2 * 6 if topology == "svd" else 2 * 3 + 2 + 5
    assert found.n_measurements == settings * 4 and found.residual < 0.01
    w = np.random.default_rng(0).normal(size=(4, 4))
    known = spgd_calibrate(
        ProtocolOnlyDriver(chip), w, iterations=1, init="model", offsets=found.offsets, newton=0
    )
    blind = spgd_calibrate(ProtocolOnlyDriver(chip), w, iterations=1, init="model", sweeps=0, newton=0)
    assert known.cosine > 0.9 > blind.cosine


def test_spgd_defaults_fit_backends_whose_ranges_differ_tenfold():
    """Without a phase law the search runs in each control's range scaled to 4 pi, so the default
    perturbation and step converge on a 0-5 V and on a 0-50 V backend alike, with no tuning."""
    results = []
    for v_max in (5.0, 50.0):
        backend = RangeBackend(v_max)
        target = backend.matrix(np.array([0.15, 0.4, 0.6, 0.85]) * v_max)
        results.append(spgd_calibrate(backend, target, iterations=2000, init="random", seed=2))
    small, large = results
    assert small.cosine > 0.99 and large.cosine > 0.99
    assert small.cosine == pytest.approx(large.cosine, abs=1e-9)  # the same search, in scaled units
    np.testing.assert_allclose(large.voltages, 10 * small.voltages, rtol=1e-9)
    assert small.settings["units"] == "fraction of the voltage range x 4 pi"


def test_a_random_start_without_a_phase_law_spreads_over_each_controls_whole_range():
    """Range-scaled coordinates (no phase law): the start is uniform over [0, 4 pi) of each control,
    so over the voltage range, not over a part of it."""
    v_max = 5.0
    backend = LoggingRangeBackend(v_max, n=16)
    spgd_calibrate(backend, backend.matrix(np.full(16, 2.0)), iterations=1, init="random", seed=0)
    # the protocol check's own settings (every control at its middle, then at its lower bound) come first
    start = next(v for v in backend.sent if not (np.allclose(v, v_max / 2) or np.allclose(v, 0.0)))
    assert np.all((start >= 0) & (start <= v_max))
    assert 0.25 * v_max < start.mean() < 0.75 * v_max and start.max() > 0.75 * v_max  # 16 uniform draws


@pytest.mark.parametrize("optimizer", ["decay", "adam"])
def test_one_spgd_step_moves_by_its_formula(optimizer):
    """One SPGD iteration, redone by hand from the settings the backend was sent: the gradient estimate
    ``(L(u + delta s) - L(u - delta s)) / (2 delta) * s`` with L = 1 - cos, then the step ``gain *
    grad`` ('decay' at t = 1) or Adam's first step ``gain * grad / (|grad| + 1e-8)``, in the range
    scaled to 4 pi.  The second iteration's two settings sit at +-delta around the point it reached."""
    v_max, delta, gain = 5.0, 0.1, 0.05
    backend = LoggingRangeBackend(v_max)
    target = backend.matrix(np.array([0.15, 0.4, 0.6, 0.85]) * v_max)
    start = np.array([0.3, 0.5, 0.45, 0.6]) * v_max
    spgd_calibrate(backend, target, iterations=2, init=start, delta=delta, gain=gain, optimizer=optimizer)
    to_u = lambda v: 4 * np.pi * v / v_max  # noqa: E731  the search's coordinates, by hand
    first = next(k for k, v in enumerate(backend.sent) if np.allclose(v, start, rtol=0, atol=1e-12))
    u0, plus, minus, plus2, minus2 = (to_u(v) for v in backend.sent[first : first + 5])
    sign = (plus - minus) / (2 * delta)
    np.testing.assert_allclose(np.abs(sign), 1.0, rtol=1e-9)
    np.testing.assert_allclose((plus + minus) / 2, u0, rtol=1e-12)
    loss = [1.0 - cosine_similarity(backend.matrix(v), target) for v in backend.sent[first + 1 : first + 3]]
    grad = (loss[0] - loss[1]) / (2 * delta) * sign
    step = gain * grad if optimizer == "decay" else gain * grad / (np.abs(grad) + 1e-8)
    np.testing.assert_allclose((plus2 + minus2) / 2, u0 - step, rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(step)) > 1e-4  # the step is large enough to be seen in the check


def test_equivalent_averages_its_reads_to_cut_the_twins_noise():
    # read noise only, std 0.01 of the full scale sqrt(n) * 1 of either probe (inputs of +-1 or 0/1).
    # The unit inputs read each entry once: one reading leaves 0.04 rms on every entry of the
    # equivalent.  The Hadamard inputs read every entry in all n readings, and solving for the matrix
    # divides that noise by sqrt(n): 0.01.  16 readings averaged: four times less again.
    n, noise = 16, 0.01
    hadamard = hadamard_inputs(n)
    for probe, entry_noise, readings_of in (
        ("probe", noise * np.sqrt(n), lambda m: m.T),  # the search's probe: the unit inputs at n = 16
        ("hadamard", noise, lambda m: hadamard @ m.T),
    ):
        errors, counts = {}, {}
        for reads in (1, 16):
            chip = SimulatedChip("paper", n, ChipConfig(detector_noise=noise), seed=1)
            w = np.random.default_rng(0).normal(size=(n, n))
            result = spgd_calibrate(chip, w, iterations=2, init="random", reads=reads, equivalent_probe=probe)
            chip.set_voltages(result.voltages)
            truth = result.gain * chip.field_matrix().numpy().real
            errors[reads] = np.sqrt(np.mean((result.equivalent - truth) ** 2)) / result.gain
            counts[reads] = result.n_measurements
            assert result.settings["reads"] == reads and result.settings["equivalent_probe"] == probe
            if reads > 1:  # the spread of the reads: one reading's noise, in the equivalent's units
                expected = noise * np.sqrt(n) * abs(result.gain)
                assert np.asarray(result.read_noise_std) == pytest.approx(np.full(n, expected), rel=0.25)
                assert np.mean(result.read_noise_std) == pytest.approx(expected, rel=0.05)
                # one reading's signal-to-noise ratio: the rms of the true readings over the noise's std
                readings = readings_of(truth / result.gain)
                snr = np.sqrt(np.mean(readings**2)) / (noise * np.sqrt(n))
                assert result.read_snr == pytest.approx(snr, rel=0.05)
            else:
                assert result.read_noise_std is None and result.read_snr is None
        assert errors[1] == pytest.approx(entry_noise, rel=0.15)
        assert errors[16] == pytest.approx(entry_noise / 4, rel=0.15)
        assert counts[16] - counts[1] == 15 * n  # 15 more readings of 16 inputs, either probe
    with pytest.raises(ValueError, match="unknown equivalent_probe 'basis'"):
        spgd_calibrate(chip, w, iterations=2, equivalent_probe="basis")


def test_progress_is_told_each_steps_cosine_and_measurements_as_the_history_records_them():
    chip = SimulatedChip("svd", 4, "typical", seed=0)
    w = np.random.default_rng(0).normal(size=(4, 4))
    seen = []
    result = spgd_calibrate(chip, w, iterations=3, init="random", seed=0, progress=lambda *a: seen.append(a))
    recorded = zip(result.cosine_history, result.measurements_history, strict=True)
    assert seen == [(k, c, n) for k, (c, n) in enumerate(recorded)][1:]  # every step after the start


def test_a_calibration_far_below_its_ceiling_is_flagged(tmp_path):
    chip = SimulatedChip("svd", 4, "typical", seed=0)  # the svd ceiling is 1
    w = np.random.default_rng(0).normal(size=(4, 4))
    with pytest.warns(UserWarning, match=r"of the topology's ceiling 1.0000"):
        bad = spgd_calibrate(chip, w, iterations=2, init="random", seed=0)
    assert bad.ceiling == 1.0 and bad.cosine < 0.9 and f"{bad.cosine:.4f}" in bad.warning
    assert bad.summary()["warning"] == bad.warning
    loaded = CalibrationResult.load(bad.save(tmp_path / "bad"))
    assert (loaded.warning, loaded.ceiling, loaded.stop) == (bad.warning, 1.0, "iterations")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        good = spgd_calibrate(chip, w, iterations=5, init="model", offsets=chip.offsets, seed=0)
    assert good.cosine > 0.99 and good.warning is None
    flagged_strictly = spgd_calibrate(chip, w, iterations=2, init="random", flag_below=0.0, seed=0)
    assert flagged_strictly.warning is None  # flag_below 0: never
    assert bad.read_snr > 10 and "signal-to-noise" not in bad.warning  # a clean reading: no advice
    noisy = SimulatedChip("svd", 4, ChipConfig(detector_noise=0.3), seed=0)
    with pytest.warns(UserWarning, match="signal-to-noise ratio is"):
        drowned = spgd_calibrate(noisy, w, iterations=2, init="random", seed=0)
    assert drowned.read_snr < 10 and f"{drowned.read_snr:.1f}" in drowned.warning
    # a chip of no known topology is flagged against its start, with the same advice when noisy
    from types import SimpleNamespace

    from sb3_photonic_snn.calibration.spgd import far_below

    ended = dict(cosine=0.3, ceiling=None, cosine_history=[0.6, 0.5])
    noisy_note = far_below(SimpleNamespace(**ended, read_snr=2.0), 0.9)
    assert "0.50 of its start 0.6000" in noisy_note and "signal-to-noise ratio is 2.0" in noisy_note
    assert "signal-to-noise" not in far_below(SimpleNamespace(**ended, read_snr=50.0), 0.9)
    assert far_below(SimpleNamespace(**ended, read_snr=2.0), 0.4) is None  # 0.3 >= 0.4 x 0.6


def test_newton_steps_average_more_readings_on_larger_targets():
    from sb3_photonic_snn.calibration import CalibrationSettings

    unit = {16: 1, 24: 4, 32: 4, 64: 16, 8: 1}  # (N / 16)^2 rounded, at least one
    for size, reads in unit.items():
        assert CalibrationSettings(init="model", probe="basis").resolve(True, size).newton_reads == reads
    for size, (probe, reads) in {16: ("basis", 1), 64: ("hadamard", 4), 128: ("hadamard", 8)}.items():
        resolved = CalibrationSettings(init="model").resolve(True, size)  # probe='auto'
        assert (resolved.probe, resolved.newton_reads) == (probe, reads)
    assert CalibrationSettings(init="model", newton_reads=3).resolve(True, 64).newton_reads == 3
    chip = SimulatedChip("paper", 6, "typical", seed=5)
    w = np.random.default_rng(3).normal(size=(6, 6))
    table = chip.offsets
    one = spgd_calibrate(chip, w, iterations=1, init="model", offsets=table, newton=1, seed=0)
    four = spgd_calibrate(
        chip, w, iterations=1, init="model", offsets=table, newton=1, newton_reads=4, seed=0
    )
    assert one.settings["newton_reads"] == 1 and four.settings["newton_reads"] == 4
    # a fresh averaged reading of the start, then the step's tried settings (two lengths at each damping),
    # each of 4 readings
    assert four.n_measurements - one.n_measurements == (4 * 6) + 2 * len(DAMPINGS) * (4 - 1) * 6
    with pytest.raises(ValueError, match="newton_reads"):
        spgd_calibrate(chip, w, iterations=1, init="model", offsets=table, newton_reads=0)


def test_a_gauss_newton_step_is_the_damped_least_squares_step_of_its_first_jacobian():
    """``min |J x + r|^2 + lam |x|^2`` (lam: each damping times the mean of J^T J's diagonal), solved here
    by lstsq on the stacked system, one step per damping in their order; later steps reuse the first
    Jacobian (the chord method)."""
    from sb3_photonic_snn.calibration.phases import GaussNewton
    from sb3_photonic_snn.photonics.jacobian import ideal_jacobian
    from sb3_photonic_snn.photonics.programming import fit_gain

    topo = Topology.build("paper", 4)
    rng = np.random.default_rng(0)
    phases = rng.uniform(0, 4 * math.pi, topo.n_controls)
    target = rng.normal(size=(4, 4))
    assert DAMPINGS == (1e-3, 1e-2, 1e-1)  # the documented ladder (docs/calibration.md, step 3)
    dampings = (1e-3, 1e-1)
    model = GaussNewton(topo, phases, target, dampings)
    ideal, jac = ideal_jacobian(topo, phases)
    jac = jac * fit_gain(ideal, target)
    for _ in range(2):  # two steps from two readings, one Jacobian
        measured = ideal + rng.normal(0, 0.05, ideal.shape)
        residual = (fit_gain(measured, target) * measured - target).ravel()
        steps = model.steps(measured)
        assert len(steps) == 2 and np.linalg.norm(steps[1]) < np.linalg.norm(steps[0])  # more damped: shorter
        for damping, step in zip(dampings, steps, strict=True):
            lam = damping * np.sum(jac**2) / topo.n_controls
            stacked = np.vstack([jac, math.sqrt(lam) * np.eye(topo.n_controls)])
            expected = np.linalg.lstsq(
                stacked, -np.concatenate([residual, np.zeros(topo.n_controls)]), rcond=None
            )
            np.testing.assert_allclose(step, expected[0], rtol=1e-8, atol=1e-10)


def test_read_noise_is_measured_per_output():
    y, spread = Meter(NoisyBackend()).repeated(np.ones(3), reads=400)
    np.testing.assert_allclose(y, np.eye(3), atol=0.1)
    assert spread == pytest.approx([0.01, 0.1, 0.5], rel=0.1)  # std / sqrt(2 * 1200) ~ 2 %


def test_range_scaled_coordinates_start_at_the_lower_bound():
    coords = Coordinates(NoisyBackend(), None, 0.05)  # no phase law: [1, 6] V scaled to [0, 4 pi)
    np.testing.assert_allclose(coords.voltages(np.array([0.0, PERIOD / 2, PERIOD])), [1.0, 3.5, 6.0])
    np.testing.assert_allclose(coords.from_voltages(np.array([1.0, 3.5, 6.0])), [0.0, PERIOD / 2, PERIOD])
    # no period to fold by: points past an end are clipped to within the margin of it
    inside = coords.keep_inside(np.array([-1.0, 3.0, PERIOD + 1.0]), 0.1)
    np.testing.assert_allclose(inside, [0.1, 3.0, PERIOD - 0.1])


def test_a_perturbation_must_fit_inside_each_phase_range_from_its_lower_end():
    chip = RaisedFloorChip("paper", 3, "ideal")
    lo, hi = (chip.phase_law.phase(b) for b in chip.voltage_bounds)
    span = float(np.min(hi - lo))  # phase(V_max) - pi: the range's width, not where it lies
    assert Coordinates(chip, chip.phase_law, 0.49 * span).lo == pytest.approx(np.full(chip.n_controls, np.pi))
    with pytest.raises(ValueError, match=r"perturbation delta=.* does not fit inside the control range"):
        Coordinates(chip, chip.phase_law, 0.5 * span)


def test_a_plateau_compares_the_last_window_with_the_one_before_once_both_are_full():
    from sb3_photonic_snn.calibration.settings import plateaued

    assert plateaued([0.5, 0.5], 1, 1e-4)  # two full windows of 1, no rise: a plateau
    assert not plateaued([0.5], 1, 1e-4)  # one window: too early to tell
    assert not plateaued([0.5, 0.5], None, 1e-4)  # no window: never
    # means over windows of 2: (0.1 + 0.3) / 2 = 0.2 before, (0.3 + 0.5) / 2 = 0.4 last: a rise of 0.2
    assert not plateaued([0.9, 0.1, 0.3, 0.3, 0.5], 2, 0.19)
    assert plateaued([0.9, 0.1, 0.3, 0.3, 0.5], 2, 0.21)


def test_nmse_objective_keeps_the_sign_of_the_cosine():
    nmse = CalibrationSettings(objective="nmse")
    assert nmse.loss(0.5) == pytest.approx(0.75) and nmse.loss(-0.5) == pytest.approx(1.25)
    assert CalibrationSettings().loss(-0.5) == pytest.approx(1.5)


def test_characterize_needs_a_model_start():
    backend = SimulatedChip("paper", 3, "ideal")
    with pytest.raises(ValueError, match="init='model'"):
        spgd_calibrate(backend, np.eye(3), init=np.full(backend.n_controls, 1.0), offsets="characterize")


def _result(cosine: float, equivalent: np.ndarray) -> CalibrationResult:
    return CalibrationResult(
        np.zeros(3), equivalent, 1.0, cosine, [cosine], [0.0], [3], 3, 0.0, 0, {"backend": "x"}
    )


def test_a_result_must_beat_min_cosine_and_may_have_zeros():
    assert "not above" in _result(0.9, np.eye(3)).problem(0.9)  # equal is not above
    assert _result(0.9001, np.eye(3)).problem(0.9) is None
    assert _result(0.9, np.diag([1.0, 2.0, 0.0])).problem() is None  # some zeros: a matrix all the same
    assert _result(0.9, np.zeros((3, 3))).problem() == (
        "the calibration measured an all-zero matrix (is the chip's light on?)"
    )
    non_finite = "the calibration produced a non-finite matrix"
    assert _result(0.9, np.diag([1.0, np.nan, 1.0])).problem() == non_finite
    assert _result(np.nan, np.eye(3)).problem() == non_finite
    failed = _result(0.99, np.eye(3))
    failed.error = "driver lost the chip"
    assert failed.problem(0.5) == "the calibration failed: driver lost the chip"  # first: why it failed


def test_the_first_adam_step_of_spgd_moves_every_control_by_the_gain():
    # Adam's bias-corrected first step is lr * g / |g|: exactly `gain` per control (the anneal starts at
    # 100 %), in range-scaled units: gain * 5 V / (4 pi) in volts
    backend, start = RecordingBackend(), np.array([2.0, 3.0, 4.0])
    target = np.diag([0.2, -0.5, 0.9])
    spgd_calibrate(backend, target, iterations=3, init=start, delta=0.05, gain=0.1, reads=1)
    # after the protocol check: the start, then two settings per iteration, u +- delta * sign; those of
    # iteration 2 are centred on u1 = u0 - step
    i = next(k for k, v in enumerate(backend.settings) if np.array_equal(v, start))
    u1 = 0.5 * (backend.settings[i + 3] + backend.settings[i + 4])
    np.testing.assert_allclose(np.abs(u1 - start), 0.1 * 5.0 / PERIOD, rtol=1e-5)


def test_a_coordinate_sweep_lands_on_the_analytic_best_of_its_control():
    from sb3_photonic_snn.calibration.phases import sweep_control

    backend, target = OneKnobBackend(), np.array([[0.3], [-0.8]])
    t = np.linspace(0, 2 * np.pi, 200_001)  # the cosine of y(t) with the target, on a fine grid
    y = np.stack([np.cos(t) + 0.4 * np.sin(t), 0.5 + 0.3 * np.sin(t)])
    best = t[np.argmax((target[:, 0] @ y) / np.linalg.norm(y, axis=0))]
    new, seen = sweep_control(Meter(backend, target), Coordinates(backend, None, 0.05), np.zeros(1), 0, 5)
    assert len(seen) == 5  # five settings spread over one period
    assert np.mod(new[0] / 2, 2 * np.pi) == pytest.approx(best, abs=0.01)  # grid step 2 pi / 720


def test_characterization_keeps_the_table_that_best_explains_the_base_matrix():
    from sb3_photonic_snn.calibration import characterize_offsets

    config = ChipConfig(phase_offsets=True, split_error_std=0.05)  # noiseless reads, an imperfect model
    chip = RecordingChip("paper", 3, config, seed=2)
    found = characterize_offsets(chip, seed=5)
    # the base setting is the one after the attenuators' readings (3 steps of each of the 2 groups of
    # non-neighbours): read it again (no noise)
    volts = chip.settings[2 * 3]
    chip.set_voltages(volts)
    base = chip.measure(np.eye(3)).T
    drive = chip.phase_law.phase(volts)
    residuals = []
    for table in found.candidates:
        model = chip.topology.ideal_matrix(th.as_tensor(table + drive)).numpy()
        residuals.append(1 - abs(cosine_similarity(model, base)))
    assert found.residual == pytest.approx(residuals[0], rel=1e-6)
    assert residuals == sorted(residuals) and residuals[-1] > residuals[0]  # best first, and they differ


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
