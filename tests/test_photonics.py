"""The chip: mesh exactness, Clements, topologies, non-idealities, the protocol's checks, energy."""

import dataclasses
import math
import os
import pathlib

import lab_driver
import numpy as np
import pytest
import torch as th
from fakes import (
    BadBoundsBackend,
    ClampAndShortBackend,
    ClampingBackend,
    FixedRowsBackend,
    Float32ReadbackBackend,
    ForgetfulBackend,
    LowClampBackend,
    MatrixBackend,
    NaNBackend,
    OffReadbackBackend,
    PlainBackend,
    ShortReadbackBackend,
    UnsetBackend,
    WrongShapeBackend,
)
from scipy.stats import ortho_group

from sb3_photonic_snn.photonics import (
    BackendError,
    ChipConfig,
    EnergySpec,
    MeshLayout,
    PhotonicBackend,
    SimulatedChip,
    Topology,
    check_backend,
    clements_decompose,
    cosine_similarity,
    estimate,
    expressivity_ceiling,
    program,
    tiled_estimate,
)
from sb3_photonic_snn.photonics.chip import PhaseLaw
from sb3_photonic_snn.photonics.heater_power import cheapest_phases, drive_power_w, naive_heater_power_w
from sb3_photonic_snn.photonics.mesh import mesh_matrix, mzi_blocks, rotation_blocks

SIZES = [4, 16, 64, 128]


def ideal_chip_for(w, topology):
    """An ideal SimulatedChip programmed to ``w``; returns the chip and the gain."""
    chip = SimulatedChip(topology, w.shape[0], "ideal")
    prog = program(w, topology)
    chip.set_voltages(chip.config.law.voltage_for(prog.phases))
    return chip, prog.gain


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("topology", ["paper", "svd"])
def test_ideal_meshes_are_orthogonal(n, topology):
    topo = Topology.build(topology, n)
    gen = np.random.default_rng(n)
    for mesh in topo.meshes:
        phases = th.as_tensor(gen.uniform(0, 4 * math.pi, mesh.n_mzis))
        m = mesh_matrix(mesh, rotation_blocks(phases))
        np.testing.assert_allclose(m @ m.T, np.eye(mesh.modes), atol=1e-10)
        mc = mesh_matrix(mesh, mzi_blocks(phases))  # the physical (complex) model, ideal couplers
        np.testing.assert_allclose(mc.conj().T @ mc, np.eye(mesh.modes), atol=1e-10)
    w = topo.ideal_matrix(th.as_tensor(gen.uniform(0, 4 * math.pi, topo.n_controls)))
    assert w.shape == (n, n)
    assert np.linalg.norm(w.numpy(), 2) <= 1 + 1e-10  # a passive chip


@pytest.mark.parametrize("n", [4, 16, 64])
@pytest.mark.parametrize("signs_at", ["output", "input"])
def test_clements_reconstructs_orthogonal(n, signs_at):
    o = ortho_group.rvs(n, random_state=1)
    phases, signs = clements_decompose(o, signs_at=signs_at)
    m = mesh_matrix(MeshLayout.rectangular(n), rotation_blocks(th.as_tensor(phases))).numpy()
    rebuilt = np.diag(signs) @ m if signs_at == "output" else m @ np.diag(signs)
    np.testing.assert_allclose(rebuilt, o, atol=1e-9)


@pytest.mark.parametrize("n", [4, 16, 64])
def test_svd_topology_reproduces_any_real_matrix(n):
    w = np.random.default_rng(n).normal(size=(n, n))
    chip, gain = ideal_chip_for(w, "svd")
    measured = chip.measure(np.eye(n)).T  # column j = response to unit input j
    assert cosine_similarity(measured, w) >= 0.999999
    np.testing.assert_allclose(gain * measured, w, atol=1e-8 * np.abs(w).max())


def test_control_counts():
    assert Topology.build("paper", 16).n_controls == 152
    assert Topology.build("svd", 16).n_controls == 256
    assert SimulatedChip("paper", 16, "ideal").n_controls == 152
    for n in SIZES:
        assert Topology.build("paper", n).n_controls == n * (n + 1) // 2 + n
        assert Topology.build("svd", n).n_controls == n * (n - 1) + n


@pytest.mark.heavy
def test_paper_ceiling_for_random_targets():
    gen = np.random.default_rng(3)
    ceilings = [expressivity_ceiling(gen.normal(size=(16, 16)), "paper") for _ in range(3)]
    assert all(0.80 <= c <= 0.92 for c in ceilings), ceilings
    # programming gives up at most a little of the ceiling to keep the matrix bright, and an ideal chip
    # programmed with those phases realizes exactly that
    w = gen.normal(size=(16, 16))
    chip, _ = ideal_chip_for(w, "paper")
    measured = chip.measure(np.eye(16)).T
    ceiling = expressivity_ceiling(w, "paper")
    assert ceiling - 0.005 <= cosine_similarity(measured, w) <= ceiling + 1e-9
    assert cosine_similarity(measured, w) == pytest.approx(program(w, "paper").cosine, abs=1e-9)
    assert np.linalg.norm(measured) > 1.5  # bright enough to read: |M|_F of 16 unit rows is 4
    # a target that lies in the family is reached exactly
    o = ortho_group.rvs(17, random_state=0)
    inside = np.diag(np.linspace(0.3, 1.0, 16)) @ o[:16, :16]
    assert expressivity_ceiling(inside, "paper") > 0.999999


@pytest.mark.parametrize("n", [*SIZES[:-1], pytest.param(SIZES[-1], marks=pytest.mark.heavy)])
@pytest.mark.parametrize("topology", ["paper", "svd"])
def test_ideal_chip_equals_ideal_model_exactly(n, topology):
    chip = SimulatedChip(topology, n, "ideal", seed=0)
    v = np.random.default_rng(0).uniform(0, chip.config.v_max, chip.n_controls)
    chip.set_voltages(v)
    model = chip.topology.ideal_matrix(th.as_tensor(chip.config.law.phase(v)))
    x = np.random.default_rng(1).normal(size=(8, n))
    np.testing.assert_array_equal(chip.measure(x), (th.as_tensor(x) @ model.T).numpy())


def _programmed(config, topology="paper", n=8, seed=0):
    chip = SimulatedChip(topology, n, config, seed=seed)
    w = np.random.default_rng(5).normal(size=(n, n))
    chip.set_voltages(chip.config.law.voltage_for(program(w, topology).phases))
    return chip


def test_loss_lowers_the_norm():
    ideal = _programmed(ChipConfig())
    lossy = _programmed(ChipConfig(loss_db_per_mzi=0.1))
    a, b = ideal.measure(np.eye(8)), lossy.measure(np.eye(8))
    assert np.linalg.norm(b) < np.linalg.norm(a) * 0.95
    assert cosine_similarity(a, b) > 0.99  # uniform loss mostly scales


def test_noise_makes_repeated_measurements_differ_and_seed_repeats():
    noisy = _programmed(ChipConfig(detector_noise=0.01))
    a, b = noisy.measure(np.eye(8)), noisy.measure(np.eye(8))
    assert not np.allclose(a, b)
    assert np.std(a - b) == pytest.approx(0.01 * math.sqrt(8) * math.sqrt(2), rel=0.3)
    again = _programmed(ChipConfig(detector_noise=0.01))
    np.testing.assert_array_equal(again.measure(np.eye(8)), a)
    quiet = _programmed(ChipConfig())
    np.testing.assert_array_equal(quiet.measure(np.eye(8)), quiet.measure(np.eye(8)))


def test_crosstalk_couples_neighbouring_heaters():
    chip = SimulatedChip("paper", 8, ChipConfig(crosstalk=0.01))
    neighbours = chip.topology.neighbour_matrix()
    k = int(np.flatnonzero(neighbours.sum(1) == 2)[0])
    v = np.zeros(chip.n_controls)
    v[k] = 5.0
    chip.set_voltages(v)
    phases = chip.phases().numpy()
    drive = chip.config.law.phase(5.0)
    assert phases[k] == pytest.approx(drive)
    for j in np.flatnonzero(neighbours[k]):
        assert phases[j] == pytest.approx(0.01 * drive)
    others = np.setdiff1d(np.arange(chip.n_controls), [k, *np.flatnonzero(neighbours[k])])
    assert np.all(phases[others] == 0)


def test_dac_quantization_makes_steps():
    chip = SimulatedChip("svd", 4, ChipConfig(dac_bits=4))
    lsb = chip.config.v_max / 15
    base = np.full(chip.n_controls, 3 * lsb)
    outputs = []
    for dv in (0.0, 0.3 * lsb, 0.45 * lsb, 0.7 * lsb):
        chip.set_voltages(base + dv)
        outputs.append(chip.measure(np.eye(4)))
    np.testing.assert_array_equal(outputs[0], outputs[1])
    np.testing.assert_array_equal(outputs[0], outputs[2])
    assert not np.allclose(outputs[0], outputs[3])


def test_adc_quantization_makes_steps():
    chip = _programmed(ChipConfig(adc_bits=6))
    y = chip.measure(np.random.default_rng(0).normal(size=(32, 8)))
    full_scale = math.sqrt(8) * 1
    levels = np.unique(np.round(y / (2 * full_scale / 63), 6))
    assert len(np.unique(y)) <= 64 and len(levels) > 3


@pytest.mark.heavy
def test_split_error_and_offsets_and_drift_change_the_matrix():
    ref = _programmed(ChipConfig()).measure(np.eye(8))
    split = _programmed(ChipConfig(split_error_std=0.05)).measure(np.eye(8))
    assert 0.9 < cosine_similarity(ref, split) < 0.99999
    offsets = _programmed(ChipConfig(phase_offsets=True)).measure(np.eye(8))
    assert cosine_similarity(ref, offsets) < 0.9
    drifting = _programmed(ChipConfig(drift_std=0.01))
    first = drifting.measure(np.eye(8))
    for _ in range(20):
        drifting.measure(np.eye(8))
    assert cosine_similarity(first, drifting.measure(np.eye(8))) < 0.9999


def test_presets_and_seeds():
    a = SimulatedChip("paper", 16, "typical", seed=7)
    b = SimulatedChip("paper", 16, "typical", seed=7)
    c = SimulatedChip("paper", 16, "typical", seed=8)
    v = np.full(a.n_controls, 3.0)
    for chip in (a, b, c):
        chip.set_voltages(v)
    np.testing.assert_array_equal(a.measure(np.eye(16)), b.measure(np.eye(16)))
    assert not np.allclose(a.measure(np.eye(16)), c.measure(np.eye(16)), atol=1e-2)
    assert isinstance(a, PhotonicBackend)
    assert SimulatedChip.from_description(a.describe()).describe() == a.describe()
    assert ChipConfig.preset("paper").drift_std == 0


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda c: c.set_voltages(np.full(c.n_controls, 11.0)), "outside"),
        (lambda c: c.set_voltages(np.full(c.n_controls, -0.1)), "outside"),
        (lambda c: c.set_voltages(np.zeros(3)), "expected 152"),
        (lambda c: c.set_voltages(np.full(c.n_controls, np.nan)), "finite"),
        (lambda c: c.measure(np.zeros((2, 5))), r"shape \(batch, 16\)"),
        (lambda c: c.measure(np.full((2, 16), np.nan)), "non-finite"),
        (lambda c: SimulatedChip("mesh", 16), "unknown topology"),
        (lambda c: SimulatedChip("paper", 1), "n must be"),
        (lambda c: SimulatedChip("paper", 16, "great"), "unknown chip preset"),
        (lambda c: ChipConfig(v_max=5.0), "phase span"),
        (lambda c: ChipConfig(phase_law="cubic"), "phase law"),
        (lambda c: ChipConfig(dac_bits=0), "dac_bits"),
        (lambda c: program(np.zeros((4, 4)), "svd"), "all zeros"),
        (lambda c: program(np.full((4, 4), np.inf), "svd"), "non-finite"),
    ],
)
def test_bad_input_raises_value_error(call, match):
    chip = SimulatedChip("paper", 16, "ideal")
    with pytest.raises(ValueError, match=match):
        call(chip)
    assert np.all(chip.get_voltages() == 0)  # nothing was applied


def test_energy_preset_reproduces_the_paper_chip():
    e = estimate(EnergySpec.preset("paper"))
    assert e["kind"] == "estimate"
    for value, target in [
        (e["throughput_tops"], 2.5),
        (e["power_w"]["total_w"], 1.8),
        (e["tops_per_w"], 1.39),
        (e["tops_per_mm2"], 0.13),
        (e["latency_ps"]["optical"], 120.0),
    ]:
        assert value == pytest.approx(target, rel=0.05)
    # heater power from programmed voltages replaces the spec's mean
    chip = SimulatedChip("paper", 16, "ideal")
    chip.set_voltages(np.full(152, chip.config.v_pi))  # each heater at P_pi
    assert chip.heater_power_w() == pytest.approx(152 * 0.025)
    assert estimate(EnergySpec(), chip.heater_power_w())["power_w"]["heaters_w"] == pytest.approx(3.8)
    with pytest.raises(ValueError, match="modulation_rate_hz"):
        EnergySpec(modulation_rate_hz=-1.0)


def test_paper_chip_heaters_at_p_pi_give_the_papers_efficiency():
    # P_pi of the paper preset is 4 mW: 152 heaters at V_pi draw 0.608 W, and with the other 1.192 W of
    # the energy model that is 1.8 W, i.e. 2 * 16^2 * 4.883e9 / 1.8 W = 1.389 TOPS/W
    chip = SimulatedChip("paper", 16, "paper")
    chip.set_voltages(np.full(152, chip.config.v_pi))
    assert chip.heater_powers_w() == pytest.approx(np.full(152, 0.004), rel=1e-4)  # 16-bit DAC
    e = estimate(EnergySpec(), chip.heater_power_w())
    assert e["power_w"]["total_w"] == pytest.approx(1.8, rel=1e-4)
    assert e["tops_per_w"] == pytest.approx(2 * 16**2 * 4.883e9 / 1e12 / 1.8, rel=1e-4)
    # naive expectation: drives uniform over 4 pi, P = P_pi * drive / pi, so 2 P_pi a heater
    assert naive_heater_power_w(ChipConfig.preset("typical"), 152) == pytest.approx(152 * 2 * 0.025, rel=1e-6)
    linear = ChipConfig(phase_law="linear", v_max=4 * 4.36)  # P ~ drive^2: mean of (d/pi)^2 is 16/3
    assert naive_heater_power_w(linear, 10) == pytest.approx(10 * 16 / 3 * 0.025, rel=1e-5)


@pytest.mark.parametrize("topology", ["paper", "svd"])
def test_cheapest_phases_keep_the_matrix_and_halve_the_heater_power(topology):
    topo = Topology.build(topology, 16)
    law, rng = PhaseLaw(), np.random.default_rng(3)
    ratios = []
    for _ in range(10):
        phases = rng.uniform(0, 4 * np.pi, topo.n_controls)
        offsets = rng.uniform(0, 2 * np.pi, topo.n_controls)
        cheap = cheapest_phases(topo, phases, offsets, law)
        before = topo.ideal_matrix(th.as_tensor(phases))
        after = topo.ideal_matrix(th.as_tensor(cheap))
        assert th.allclose(after, before, atol=1e-12)
        power = [drive_power_w(law, 25.0, np.mod(p - offsets, 4 * np.pi)).sum() for p in (phases, cheap)]
        ratios.append(power[1] / power[0])
    # every control ends at the cheaper of two drives half a period apart: min of d and d + 2 pi (mod
    # 4 pi) with d uniform is uniform over [0, 2 pi), half the naive mean under the power law
    assert 0.45 < np.mean(ratios) < 0.56


def test_cheapest_phases_by_hand_on_the_smallest_paper_mesh():
    # n=2: MZIs on modes (0,1), (1,2), (0,1), then 2 attenuators; zero offsets, drive = phase mod 4 pi.
    # Free sign -1 on the dark mode 2: MZI 0 at 3 pi goes to pi (-1 on modes 0, 1, now all modes -1);
    # MZI 1 (equal signs) keeps 0.25 pi; MZI 2 keeps pi; the attenuators absorb -1: 0.5 pi -> 1.5 pi
    # (-(0.5 pi) + 2 pi) and 3.5 pi -> 1.5 pi (3.5 pi + 2 pi): 5.25 pi of drive against 8.25 pi.
    # (Free sign +1 mirrors MZIs 1 and 2 and costs 5.75 pi.)
    topo = Topology.build("paper", 2)
    pi = np.pi
    phases = np.array([3, 0.25, 1, 0.5, 3.5]) * pi
    cheap = cheapest_phases(topo, phases, 0.0, PhaseLaw())
    assert np.mod(cheap, 4 * pi) == pytest.approx(np.array([1, 0.25, 1, 1.5, 1.5]) * pi)
    assert th.allclose(topo.ideal_matrix(th.as_tensor(cheap)), topo.ideal_matrix(th.as_tensor(phases)))


RL_MODULES = ("stable_baselines3", "gymnasium", "rl_zoo3")
OUR_RL_MODULES = ("policies", "td3", "callbacks", "evaluation", "persistence", "mzi_layers", "fast", "cli")


def _imported_modules(path):
    import ast

    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.module


@pytest.mark.heavy
def test_photonics_and_calibration_have_no_rl_imports():
    """Every file of photonics/, calibration/ and remote/ (none skipped), read as code, plus a fresh
    interpreter that imports the three packages and must not load any RL module."""
    import subprocess
    import sys

    root = pathlib.Path(__file__).resolve().parents[1] / "sb3_photonic_snn"
    files = sorted(p for d in ("photonics", "calibration", "remote") for p in (root / d).glob("*.py"))
    assert {p.parent.name for p in files} == {"photonics", "calibration", "remote"} and len(files) >= 10
    banned = (*RL_MODULES, *(f"sb3_photonic_snn.{m}" for m in OUR_RL_MODULES))
    for path in files:
        for module in _imported_modules(path):
            assert not module.startswith(banned), f"{path.parent.name}/{path.name} imports {module}"
    probe = (
        "import sys, sb3_photonic_snn.photonics, sb3_photonic_snn.calibration, sb3_photonic_snn.remote; "
        f"print([m for m in sys.modules if m.startswith({banned!r})])"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_couplers_are_50_50_at_zero_error_and_batch_over_any_leading_shape():
    from sb3_photonic_snn.photonics.mesh import couplers

    half = couplers(th.zeros(1))[0]
    th.testing.assert_close(half, th.tensor([[1, 1j], [1j, 1]], dtype=th.complex128) / math.sqrt(2))
    eps = th.linspace(-0.1, 0.1, 12, dtype=th.float64).reshape(3, 4)
    batched = couplers(eps)
    assert batched.shape == (3, 4, 2, 2)
    for i in range(3):
        for j in range(4):
            a = math.pi / 4 + eps[i, j].item()
            by_hand = th.tensor([[math.cos(a), 1j * math.sin(a)], [1j * math.sin(a), math.cos(a)]])
            th.testing.assert_close(batched[i, j], by_hand.to(th.complex128))


def test_same_chip_names_each_identity_field_that_differs():
    from sb3_photonic_snn.photonics.backend import describe_backend, same_chip

    saved = describe_backend(SimulatedChip("paper", 8, "typical", seed=1))
    assert same_chip(saved, SimulatedChip("paper", 8, "typical", seed=1)) == []
    differ = same_chip(saved, SimulatedChip("paper", 16, "ideal", seed=2))
    assert {line.split(":")[0] for line in differ} == {"n", "preset", "seed"}  # a SimulatedChip's identity
    assert "n: saved 8, now 16" in differ


@pytest.mark.parametrize("restarts", [1, 3])
def test_fit_paper_returns_the_best_of_its_restarts(monkeypatch, restarts):
    # the polar start and restarts - 1 random ones, each fitted; the best cosine of them is returned
    from sb3_photonic_snn.photonics import programming

    w = np.random.default_rng(4).normal(size=(5, 5))
    fitted, fit = [], programming._fit_from

    def spy(o0, wt, *args):
        o, d = fit(o0, wt, *args)
        fitted.append(programming.cosine_similarity(d[:, None] * o[:5, :5], w))
        return o, d

    monkeypatch.setattr(programming, "_fit_from", spy)
    _, _, cos = programming.fit_paper(w, 5, restarts=restarts, iterations=40, seed=1)
    assert len(fitted) == restarts and cos == max(fitted)


# --- chip.py: the phase law, the config and its presets, the simulated chip's non-idealities -----------


def test_phase_law_defaults_and_both_laws_by_hand():
    # docs/design.md: power law, V_pi 4.36 V; phase = pi (V/V_pi)^2 or pi V/V_pi
    assert PhaseLaw() == PhaseLaw("power", 4.36)
    power, linear = PhaseLaw("power", 2.0), PhaseLaw("linear", 2.0)
    assert power.phase(4.0) == pytest.approx(4 * math.pi) and linear.phase(4.0) == pytest.approx(2 * math.pi)
    assert power.voltage(np.array([0.0, math.pi, 4 * math.pi])) == pytest.approx([0.0, 2.0, 4.0])
    assert linear.voltage(np.array([0.0, math.pi, 4 * math.pi])) == pytest.approx([0.0, 2.0, 8.0])
    # (0.5 pi - pi) mod 4 pi = 3.5 pi of drive; no offset: 5 pi mod 4 pi = pi
    assert power.voltage_for(0.5 * math.pi, math.pi) == pytest.approx(2.0 * math.sqrt(3.5))
    assert power.voltage_for(5 * math.pi) == pytest.approx(2.0)
    with pytest.raises(ValueError, match=">= 0"):
        power.voltage(np.array([-1e-9]))
    for v_pi in (0.0, -1.0):
        with pytest.raises(ValueError, match="v_pi must be > 0"):
            PhaseLaw("power", v_pi)


def test_chip_config_defaults_are_the_ideal_preset_with_the_documented_drive():
    # docs/design.md's table: power law, V_pi 4.36 V, V_max 10.8 V, P_pi 25 mW; every effect off
    cfg = ChipConfig()
    assert ChipConfig.preset("ideal") == cfg
    assert (cfg.phase_law, cfg.v_pi, cfg.v_max, cfg.p_pi_mw) == ("power", 4.36, 10.8, 25.0)
    assert not cfg.phase_offsets and cfg.dac_bits is None and cfg.adc_bits is None
    effects = ("split_error_std", "loss_db_per_mzi", "crosstalk", "detector_noise", "drift_std")
    assert all(getattr(cfg, name) == 0 for name in effects)
    assert cfg.law == PhaseLaw("power", 4.36)
    assert cfg.phase_span == pytest.approx(math.pi * (10.8 / 4.36) ** 2)
    other = ChipConfig(v_pi=2.0, v_max=4.5)  # the span and the law follow v_pi
    assert other.phase_span == pytest.approx(math.pi * 2.25**2) and other.law.v_pi == 2.0


# The ``typical`` preset's figures, from the design notes' literature table (torchonn's power law and
# V_pi 4.36 V; P_pi about 25 mW per pi; 0.1 dB per MZI and 1 % crosstalk, FICONN and torchonn; 16-bit
# DACs over 0 to V_max; a split error of 3 % within the 2-6 % range; read noise a few tenths of a percent
# of full scale; a slow drift), as docs/design.md's table states them.
TYPICAL = {
    "phase_law": "power", "v_pi": 4.36, "v_max": 10.8, "p_pi_mw": 25.0, "phase_offsets": True,
    "split_error_std": 0.03, "loss_db_per_mzi": 0.1, "crosstalk": 0.01, "dac_bits": 16,
    "detector_noise": 0.002, "adc_bits": 12, "drift_std": 1e-5,
}  # fmt: skip


def test_typical_and_paper_presets_hold_the_documented_figures():
    # the literature figures (typical) and ChipConfig.preset's note (paper: drift off, P_pi 4 mW)
    typical, expected = ChipConfig.preset("typical"), TYPICAL
    assert typical.to_dict() == expected
    assert ChipConfig.preset("paper").to_dict() == {**expected, "drift_std": 0.0, "p_pi_mw": 4.0}
    assert ChipConfig.from_dict(typical.to_dict()) == typical
    with pytest.raises(ValueError, match="unknown ChipConfig fields"):
        ChipConfig.from_dict({**expected, "gain": 2.0})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(v_max=-11.0), "v_max must be > 0"),  # a negative range squares to a long span
        (dict(v_max=0.0), "v_max must be > 0"),
        (dict(split_error_std=-0.01), "split_error_std"),
        (dict(loss_db_per_mzi=-0.1), "loss_db_per_mzi"),
        (dict(crosstalk=-0.01), "crosstalk"),
        (dict(detector_noise=-0.01), "detector_noise"),
        (dict(drift_std=-1e-5), "drift_std"),
        (dict(dac_bits=1), "dac_bits"),
        (dict(dac_bits=33), "dac_bits"),
        (dict(dac_bits=8.0), "dac_bits"),
        (dict(adc_bits=1), "adc_bits"),
        (dict(adc_bits=33), "adc_bits"),
        (dict(v_pi=0.0), "v_pi"),
    ],
)
def test_chip_config_refuses_each_out_of_range_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ChipConfig(**kwargs)


def test_chip_config_accepts_the_edges_of_its_ranges():
    ChipConfig(v_max=2 * 4.36)  # exactly the 4 pi an MZI needs
    for bits in (2, 32):
        assert ChipConfig(dac_bits=bits, adc_bits=bits).dac_bits == bits


def test_simulated_chip_defaults_are_the_documented_ones():
    # SimulatedChip's signature: topology "paper", n 16, the "typical" preset, seed 0
    chip = SimulatedChip()
    assert chip.describe() == SimulatedChip("paper", 16, "typical", 0).describe()
    assert chip.config == ChipConfig.preset("typical") and chip.preset == "typical"
    assert chip.describe()["backend"] == "SimulatedChip"  # the class a description names
    assert (chip.n_inputs, chip.n_outputs, chip.n_controls) == (16, 16, 152)
    custom = SimulatedChip("svd", 4, ChipConfig(), seed=3)
    assert custom.preset == "custom" and custom.seed == 3
    assert (custom.n_inputs, custom.n_outputs, custom.n_controls) == (4, 4, 16)
    text = repr(custom)
    assert all(part in text for part in ("'svd'", "n=4", "preset='custom'", "seed=3"))


def test_fabrication_offsets_are_uniform_over_one_period():
    # ChipConfig: offsets uniform in [0, 2 pi): 152 draws reach near both ends, none outside
    offsets = SimulatedChip("paper", 16, ChipConfig(phase_offsets=True), seed=0).offsets
    assert offsets.shape == (152,) and np.all((offsets >= 0) & (offsets < 2 * math.pi))
    assert offsets.min() < 0.2 and offsets.max() > 2 * math.pi - 0.2
    assert abs(offsets.mean() - math.pi) < 0.3
    assert np.all(SimulatedChip("paper", 16, ChipConfig(), seed=0).offsets == 0)


def test_coupler_errors_build_the_physical_mesh_of_the_seeds_draws():
    """The chip with split errors is mzi_blocks with errors N(0, std), drawn by the seed's generator
    (offsets first, then in/out coupler errors), the attenuators being the bar port of one such MZI."""
    from sb3_photonic_snn.photonics.mesh import mzi_blocks

    std = 0.05
    for topology in ("paper", "svd"):
        chip = SimulatedChip(topology, 4, ChipConfig(split_error_std=std), seed=4)
        v = np.random.default_rng(0).uniform(0, chip.config.v_max, chip.n_controls)
        chip.set_voltages(v)
        eps = np.random.default_rng(4).normal(0.0, std, (2, chip.n_controls))
        phases = th.as_tensor(chip.config.law.phase(v))
        blocks = mzi_blocks(phases, th.as_tensor(eps[0]), th.as_tensor(eps[1]))
        mesh_blocks, atten = chip.topology.split(blocks.movedim(0, -1))
        expected = chip.topology.compose([b.movedim(-1, 0) for b in mesh_blocks], atten[0, 0])
        th.testing.assert_close(chip.field_matrix(), expected)
        np.testing.assert_allclose(chip.measure(np.eye(4)), expected.real.numpy().T, atol=1e-12)


def test_insertion_loss_is_an_amplitude_factor_per_mzi_by_hand():
    # paper n=2 at zero voltages: every block is I, the attenuators pass 1; mode 0 crosses two MZIs and
    # its attenuator, mode 1 three and its attenuator: diag(a^3, a^4) with a = 10^(-dB/20)
    a = 10 ** (-0.5 / 20)
    chip = SimulatedChip("paper", 2, ChipConfig(loss_db_per_mzi=0.5))
    np.testing.assert_allclose(chip.measure(np.eye(2)), np.diag([a**3, a**4]), atol=1e-12)


def test_one_dimensional_and_tensor_inputs_are_one_batch_and_are_counted():
    chip = _programmed(ChipConfig(), "svd")
    x = np.random.default_rng(0).normal(size=8)
    y = chip.measure(x)
    assert y.shape == (1, 8)
    np.testing.assert_array_equal(chip.measure(th.as_tensor(x[None])), y)
    chip.measure(np.ones((3, 8)))
    assert chip.n_measurements == 5
    with pytest.raises(ValueError, match=r"shape \(batch, 8\)"):
        chip.measure(np.ones((2, 8, 8)))  # three dimensions, though the last is N


def test_voltage_bounds_are_zero_to_v_max_and_both_ends_are_accepted():
    chip = SimulatedChip("svd", 4, "ideal")
    lo, hi = chip.voltage_bounds
    np.testing.assert_array_equal(lo, np.zeros(16))
    np.testing.assert_array_equal(hi, np.full(16, 10.8))
    for v in (lo, hi):
        chip.set_voltages(v)
        np.testing.assert_array_equal(chip.get_voltages(), v)


def test_read_noise_scales_with_the_inputs_full_scale():
    # docs/design.md: read noise std = detector_noise * sqrt(N) * max|x|; here max|x| = 3
    noisy = _programmed(ChipConfig(detector_noise=0.01), "svd")
    x = 3 * np.eye(8)
    diff = noisy.measure(x) - noisy.measure(x)
    assert np.std(diff) == pytest.approx(0.01 * math.sqrt(8) * 3 * math.sqrt(2), rel=0.3)


def test_adc_readings_are_whole_steps_of_the_full_scale_and_clip_at_the_lowest_code():
    # step = 2 full_scale / (2^bits - 1), full_scale = sqrt(N) max|x|; codes never below -2^(bits-1)
    chip = _programmed(ChipConfig(adc_bits=6), "svd")
    x = np.random.default_rng(0).uniform(-2, 2, (16, 8))
    step = 2 * math.sqrt(8) * np.abs(x).max() / 63
    exact = _programmed(ChipConfig(), "svd").measure(x)
    codes = chip.measure(x) / step
    np.testing.assert_allclose(codes, np.round(codes), atol=1e-9)
    assert np.abs(codes * step - exact).max() <= step / 2 + 1e-12
    loud = _programmed(ChipConfig(adc_bits=4, detector_noise=1.0), "svd")
    codes = loud.measure(np.eye(8) * np.ones((8, 1))) / (2 * math.sqrt(8) / 15)
    assert codes.min() == pytest.approx(-8) and codes.max() <= 8 + 1e-9


def test_dac_rounds_each_voltage_to_its_nearest_code():
    # 4 bits over 0 to 10.8 V: step 0.72 V; 1.0 V -> 0.72, 1.1 V -> 1.44, 10.8 V stays
    chip = SimulatedChip("svd", 2, ChipConfig(dac_bits=4))
    chip.set_voltages(np.array([1.0, 1.1, 10.8, 0.0]))
    assert chip.applied_voltages() == pytest.approx([0.72, 1.44, 10.8, 0.0])
    np.testing.assert_array_equal(chip.get_voltages(), [1.0, 1.1, 10.8, 0.0])  # what was set, unquantized


def test_drift_is_a_random_walk_of_std_drift_times_root_vectors():
    # ChipConfig: drift_std rad per measured input vector: 100 vectors move each offset N(0, 0.01 * 10)
    chip = SimulatedChip("paper", 16, ChipConfig(drift_std=0.01), seed=0)
    before = chip.offsets.copy()
    chip.measure(np.ones((100, 16)))
    moved = chip.offsets - before
    assert np.std(moved) == pytest.approx(0.1, rel=0.2) and abs(np.mean(moved)) < 0.03
    still = SimulatedChip("paper", 16, ChipConfig(), seed=0)
    still.measure(np.ones((100, 16)))
    assert np.all(still.offsets == 0)


def test_heater_power_is_p_pi_times_v_squared_over_v_pi_squared():
    # P = V^2 / R with R = V_pi^2 / P_pi: at V_max, P_pi (V_max / V_pi)^2
    chip = SimulatedChip("svd", 2, ChipConfig(p_pi_mw=10.0))
    chip.set_voltages(np.array([0.0, 4.36, 10.8, 4.36]))
    assert chip.heater_powers_w() == pytest.approx([0.0, 0.010, 0.010 * (10.8 / 4.36) ** 2, 0.010])
    assert chip.heater_power_w() == pytest.approx(0.010 * (2 + (10.8 / 4.36) ** 2))


def test_a_description_rebuilds_the_drifted_chip_and_refuses_bad_offsets():
    chip = SimulatedChip("svd", 4, ChipConfig(phase_offsets=True, drift_std=0.05), seed=2)
    chip.set_voltages(np.full(16, 3.0))
    chip.measure(np.eye(4))  # the offsets drift
    desc = chip.describe()
    assert desc["offsets"] == chip.offsets.tolist() and desc["preset"] == "custom"
    again = SimulatedChip.from_description(desc)
    np.testing.assert_array_equal(again.offsets, chip.offsets)
    fresh = SimulatedChip.from_description({k: v for k, v in desc.items() if k not in ("offsets", "preset")})
    np.testing.assert_array_equal(fresh.offsets, SimulatedChip("svd", 4, chip.config, seed=2).offsets)
    assert fresh.preset == "custom"
    assert SimulatedChip.from_description(SimulatedChip().describe()).preset == "typical"
    for offsets in (desc["offsets"][:-1], [np.nan] * 16):
        with pytest.raises(ValueError, match="offsets"):
            SimulatedChip.from_description({**desc, "offsets": offsets})


def test_insertion_loss_is_an_amplitude_factor_per_component():
    """svd topology at N=2: every path crosses one MZI of each mesh and one attenuator, so the loss
    scales the whole matrix by 10^(-3 L / 20)."""
    ideal = SimulatedChip("svd", 2, ChipConfig(), seed=0)
    lossy = SimulatedChip("svd", 2, ChipConfig(loss_db_per_mzi=0.1), seed=0)
    v = np.full(ideal.n_controls, 3.0)
    for chip in (ideal, lossy):
        chip.set_voltages(v)
    ratio = lossy.measure(np.eye(2)) / ideal.measure(np.eye(2))
    np.testing.assert_allclose(ratio, 10 ** (-3 * 0.1 / 20), rtol=1e-10)


def test_drift_is_a_random_walk_whose_step_grows_with_the_root_of_the_inputs():
    chip = SimulatedChip("paper", 16, ChipConfig(drift_std=0.01), seed=0)
    before = chip.offsets.copy()
    chip.measure(np.eye(16).repeat(25, 0))  # 400 input vectors in one call: std 0.01 * sqrt(400) = 0.2
    change = chip.offsets - before
    assert 0.2 * 0.85 < change.std() < 0.2 * 1.15  # 152 controls: about 6 % sampling error


def test_adc_readings_sit_on_the_quantization_grid():
    """Step = 2 * full scale / (2^bits - 1), full scale = sqrt(N) * max|x| (the auto-ranging amplifier)."""
    chip = SimulatedChip("paper", 4, ChipConfig(adc_bits=4), seed=0)
    chip.set_voltages(np.full(chip.n_controls, 2.0))
    x = np.random.default_rng(0).uniform(-0.5, 0.5, (64, 4))
    y = chip.measure(x)
    step = 2 * math.sqrt(4) * np.abs(x).max() / (2**4 - 1)
    levels = y / step
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-9)
    assert len(np.unique(np.round(levels))) > 4 and (np.abs(np.round(levels)) % 2 == 1).any()


# --- counts.py, energy.py, heater_power.py --------------------------------------------------------------


def test_is_count_takes_whole_numbers_from_one_and_never_a_bool():
    from sb3_photonic_snn.photonics.counts import is_count

    assert is_count(1) and is_count(16) and is_count(np.int64(3)) and is_count(np.uint8(1))
    for value in (0, -2, True, False, 2.0, np.float64(3.0), "4", None, np.int64(0)):
        assert not is_count(value), value


def test_energy_spec_defaults_give_the_papers_chip_part_by_part():
    """By hand from EnergySpec's defaults: 2 * 16^2 * 4.883e9 ops/s; heaters 152 * 4 mW, laser
    100 mW / 0.2, modulators 16 * 20 mW, detectors 16 * 10 mW, DAC/ADC 16 * 13.25 mW (1.8 W in all);
    light over 8.25 mm at group index 4.36 (about 120 ps); 2.37 x 8.25 mm^2."""
    spec = EnergySpec()
    assert EnergySpec.preset("paper") == spec
    e = estimate(spec)
    ops = 2 * 16**2 * 4.883e9
    assert e["throughput_tops"] == pytest.approx(ops / 1e12, rel=1e-12)
    parts = dict(heaters_w=0.608, laser_w=0.5, modulators_w=0.32, detectors_tia_w=0.16, dac_adc_w=0.212)
    assert e["power_w"] == pytest.approx({**parts, "total_w": 1.8}, rel=1e-12)
    assert e["tops_per_w"] == pytest.approx(ops / 1e12 / 1.8, rel=1e-12)
    assert e["tops_per_mm2"] == pytest.approx(ops / 1e12 / (2.37 * 8.25), rel=1e-12)
    assert e["energy_per_op_pj"] == pytest.approx(1.8 / ops * 1e12, rel=1e-12)
    optical = 8.25e-3 * 4.36 / 299_792_458.0 * 1e12
    assert e["latency_ps"] == pytest.approx(
        dict(optical=optical, electronics=0.0, averaging=0.0, total=optical), rel=1e-12
    )
    assert e["reads"] == 1 and e["spec"] == dataclasses.asdict(spec)
    assert estimate(spec) == estimate(spec, None, 1)  # the defaults spelt out
    assert estimate(spec, 1.0)["power_w"]["total_w"] == pytest.approx(1.8 - 0.608 + 1.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(n=0),
        dict(modulation_rate_hz=0.0),
        dict(area_mm2=0.0),
        dict(laser_wall_plug_efficiency=0.0),
        dict(laser_wall_plug_efficiency=1.5),
        dict(n_heaters=-1),
        dict(group_index=float("inf")),
        dict(heater_power_mw=float("nan")),
    ],
)
def test_energy_spec_refuses_each_impossible_field(kwargs):
    with pytest.raises(ValueError, match=r"EnergySpec|laser_wall_plug_efficiency"):
        EnergySpec(**kwargs)


def test_energy_spec_accepts_its_edges_and_names_its_one_preset():
    assert EnergySpec(laser_wall_plug_efficiency=1.0, n=1, n_heaters=0).n == 1
    with pytest.raises(ValueError, match="unknown energy preset"):
        EnergySpec.preset("typical")
    for reads in (True, 2.0, 0):
        with pytest.raises(ValueError, match="reads must be an int >= 1"):
            estimate(EnergySpec(), reads=reads)


def test_tiled_estimate_defaults_and_the_heaters_of_all_tiles():
    spec = EnergySpec()
    one, single = estimate(spec), tiled_estimate(spec, 1)  # one tile is one chip
    for key in ("throughput_tops", "tops_per_w", "tops_per_mm2", "energy_per_op_pj", "power_w"):
        assert single[key] == pytest.approx(one[key])
    assert single["chips"] == 1 and single["tiles"] == 1
    with pytest.raises(ValueError, match="n_tiles must be >= 1"):
        tiled_estimate(spec, 0)
    # the heaters' power given is all tiles' together: four chips hold it all, one reprogrammed chip
    # holds one tile's share at a time
    four = tiled_estimate(spec, 4, heater_power_w=2.0)
    assert four["power_w"]["heaters_w"] == pytest.approx(2.0)
    again = tiled_estimate(spec, 4, reprogram=True, heater_power_w=2.0)
    assert again["power_w"]["heaters_w"] == pytest.approx(0.5)
    # reprogram_s defaults to 0: a forward is the four tiles' vectors and their optical latencies
    chip_s = one["latency_ps"]["optical"] * 1e-12
    assert again["latency_per_forward_s"] == pytest.approx(4 / spec.modulation_rate_hz + 4 * chip_s)
    assert again["reprogram_s"] == 0.0 and "duty" not in four and "reprogram_s" not in four
    assert again == tiled_estimate(spec, 4, True, 0.0, 2.0, 1)
    # density: four chips' area, or one
    assert four["tops_per_mm2"] == pytest.approx(four["throughput_tops"] / (4 * spec.area_mm2))
    assert again["tops_per_mm2"] == pytest.approx(again["throughput_tops"] / spec.area_mm2)
    ops = 2 * 16**2 * spec.modulation_rate_hz
    assert four["power_w"]["total_w"] == pytest.approx(4 * (1.8 - 0.608 + 0.5))
    assert four["energy_per_op_pj"] == pytest.approx(4 * (1.8 - 0.608 + 0.5) / (4 * ops) * 1e12)


def test_drive_power_by_hand_under_both_laws():
    # P = V^2 / R, R = V_pi^2 / P_pi: the power law drives pi, 2 pi at P_pi, 2 P_pi; the linear law at
    # P_pi, 4 P_pi
    drives = np.array([0.0, math.pi, 2 * math.pi])
    assert drive_power_w(PhaseLaw("power", 3.0), 10.0, drives) == pytest.approx([0.0, 0.010, 0.020])
    assert drive_power_w(PhaseLaw("linear", 3.0), 10.0, drives) == pytest.approx([0.0, 0.010, 0.040])


def test_naive_heater_power_by_hand_with_two_samples():
    # two midpoints of [0, 4 pi): pi and 3 pi; under the linear law (d/pi)^2 is 1 and 9: 5 P_pi a heater
    linear = ChipConfig(phase_law="linear", v_max=4 * 4.36)
    assert naive_heater_power_w(linear, 3, samples=2) == pytest.approx(3 * 5 * 0.025)
    assert naive_heater_power_w(linear, 3) == naive_heater_power_w(linear, 3, samples=4096)


def test_cheapest_phases_defaults_are_no_offsets_and_the_default_law():
    # the hand-worked n=2 case of test_cheapest_phases_by_hand_on_the_smallest_paper_mesh, defaults omitted
    topo = Topology.build("paper", 2)
    phases = np.array([3, 0.25, 1, 0.5, 3.5]) * np.pi
    assert np.mod(cheapest_phases(topo, phases), 4 * np.pi) == pytest.approx(
        np.array([1, 0.25, 1, 1.5, 1.5]) * np.pi
    )
    with pytest.raises(ValueError, match="expected 5 phases"):
        cheapest_phases(topo, phases[:4])


# --- backend.py, backend_checker.py ---------------------------------------------------------------------


def test_describe_backend_gives_the_sizes_of_a_backend_without_describe():
    from sb3_photonic_snn.photonics.backend import describe_backend

    assert describe_backend(PlainBackend()) == {
        "backend": "PlainBackend",
        "n_inputs": 3,
        "n_outputs": 2,
        "n_controls": 4,
    }
    chip = SimulatedChip("svd", 4, "ideal")
    assert describe_backend(chip) == chip.describe()


def test_same_chip_compares_every_identity_field_both_descriptions_hold():
    from sb3_photonic_snn.photonics.backend import describe_backend, same_chip

    def fields(saved, backend):
        return [line.split(":")[0] for line in same_chip(saved, backend)]

    saved = describe_backend(PlainBackend())
    assert fields(saved, PlainBackend()) == []
    assert fields(saved, PlainBackend(n_in=5, n_out=1)) == ["n_inputs", "n_outputs"]
    other = {**saved, "backend": "Other", "n_controls": 9, "serial": "X"}  # serial: the backend has none
    assert fields(other, PlainBackend()) == ["backend", "n_controls"]
    lab = describe_backend(lab_driver.LabChip(n=2))
    assert fields(lab, lab_driver.LabChip(n=2, serial="LAB-0002")) == ["serial"]
    svd = describe_backend(SimulatedChip("svd", 8, "typical", seed=1))
    assert fields(svd, SimulatedChip("paper", 8, "typical", seed=1)) == ["topology"]


def test_load_backend_refuses_each_malformed_spec_and_a_failing_factory():
    from sb3_photonic_snn.photonics import BackendError
    from sb3_photonic_snn.photonics.backend import load_backend

    for spec, says in (
        ("lab_driver:", "module:factory"),
        (":make_chip", "module:factory"),
        ("math:pi", "no callable 'pi'"),
        ("math:sqrt", r"math:sqrt\(\) failed: TypeError"),
        ("builtins:object", "lacks protocol member"),
    ):
        with pytest.raises(BackendError, match=says):
            load_backend(spec)
    chip = load_backend("lab_driver:make_chip")  # checked without measurements
    assert chip.measured_vectors == 0


def test_check_backend_measures_by_default_and_not_when_told_not_to():
    from sb3_photonic_snn.photonics import check_backend

    backend = PlainBackend()
    check_backend(backend, measure=False)
    assert backend.measured == 0
    check_backend(backend)
    assert backend.measured == 3 + 3  # the unit inputs, then a batch of three


def _checker_error(backend, **kwargs):
    from sb3_photonic_snn.photonics import BackendError, check_backend

    with pytest.raises(BackendError) as err:
        check_backend(backend, **kwargs)
    return str(err.value)


def test_check_backend_names_every_bad_size_and_bad_bounds():
    bad = PlainBackend()
    bad.n_inputs, bad.n_controls = 0, True
    said = _checker_error(bad)
    assert "n_inputs must be an int >= 1" in said and "n_controls must be an int >= 1" in said
    assert "n_outputs" not in said and "; " in said
    short = PlainBackend(hi=np.full(3, 1.0))  # only the upper bounds of the wrong shape
    short.hi = np.full(3, 1.0)
    assert "voltage_bounds must be two arrays of shape (4,)" in _checker_error(short)
    assert "must be finite" in _checker_error(PlainBackend(hi=[1.0, 1.0, 1.0, np.inf]))
    assert "(1 are not)" in _checker_error(PlainBackend(lo=[2.0, 0, 0, 0], hi=[1.0, 1, 1, 1]))


def test_check_backend_finds_a_backend_that_accepts_values_below_its_bounds():
    said = _checker_error(LowClampBackend())
    assert "below the lower bound" in said and "above the upper" not in said


def test_check_backend_reads_back_voltages_to_a_relative_1e_6():
    from sb3_photonic_snn.photonics import check_backend

    check_backend(Float32ReadbackBackend())
    assert "get_voltages does not return" in _checker_error(OffReadbackBackend())
    assert "get_voltages does not return" in _checker_error(ShortReadbackBackend())


def test_check_backend_checks_a_batch_of_three_and_lists_every_problem():
    said = _checker_error(FixedRowsBackend(n_in=4))
    assert "measure of 3 inputs returned shape (4, 2), not (3, 2)" in said
    assert "measure of 4 inputs" not in said

    said = _checker_error(ClampAndShortBackend())
    assert all(part in said for part in ("above the upper", "below the lower", "measure of 3 inputs"))


def test_check_backend_leaves_a_chip_whose_voltages_it_cannot_restore_at_the_midpoint():
    from sb3_photonic_snn.photonics import check_backend

    backend = UnsetBackend()
    check_backend(backend)
    np.testing.assert_array_equal(backend.get_voltages(), np.full(4, 5.4))


def test_short_span_warnings_count_the_short_controls_from_their_own_lower_bounds():
    from sb3_photonic_snn.photonics import check_backend

    v_pi = 2.0
    # the power law from lo = v_pi sqrt(2): to v_pi sqrt(5.5) spans 3.5 pi, to v_pi sqrt(7) 5 pi
    backend = PlainBackend(lo=np.full(4, v_pi * math.sqrt(2)), hi=v_pi * np.sqrt([5.5, 7.0, 7.0, 7.0]))
    backend.phase_law = PhaseLaw("power", v_pi)
    with pytest.warns(UserWarning, match=r"1 of 4 controls span only 3\.50 pi") as said:
        check_backend(backend)
    if "MUTANT_UNDER_TEST" not in os.environ:  # mutmut's trampolines add a frame to every call
        assert said[0].filename == __file__  # attributed to the caller of check_backend
    import warnings

    backend.phase_law = object()  # no phase(): nothing to check
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_backend(backend)
    # 4 pi short by round-off only (a relative 1e-12) is the full turn
    backend.hi = v_pi * np.sqrt(np.full(4, 2 + 4 * (1 - 1e-12)))
    backend.phase_law = PhaseLaw("power", v_pi)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_backend(backend)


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


# --- mesh.py, clements.py, programming.py ---------------------------------------------------------------


def test_rectangular_layout_by_hand_and_its_counts():
    # 4 modes: columns of MZIs on modes (0,1),(2,3) | (1,2) | (0,1),(2,3) | (1,2)
    layout = MeshLayout.rectangular(4)
    assert layout.top.tolist() == [0, 2, 1, 0, 2, 1]
    assert layout.column_slices == ((0, 2), (2, 3), (3, 5), (5, 6))
    assert layout.column_of.tolist() == [0, 0, 1, 2, 2, 3]
    assert MeshLayout.rectangular(2).column_slices == ((0, 1),)  # the empty second column dropped
    for modes in range(2, 10):  # N(N-1)/2 MZIs in N columns (one for N = 2)
        layout = MeshLayout.rectangular(modes)
        assert layout.n_mzis == modes * (modes - 1) // 2 and layout.modes == modes
        assert len(layout.column_slices) == (modes if modes > 2 else 1)
    for n in (2, 3, 5):
        assert Topology.build("paper", n).n_mesh_controls == n * (n + 1) // 2
        assert Topology.build("paper", n).n_controls == n * (n + 1) // 2 + n
        assert Topology.build("svd", n).n_controls == n * (n - 1) + n


def test_rotation_and_physical_mzi_blocks_by_hand():
    # R(theta/2) = [[cos, -sin], [sin, cos]]; at theta = pi that is [[0, -1], [1, 0]]
    from sb3_photonic_snn.photonics.mesh import mzi_blocks

    th.testing.assert_close(
        rotation_blocks(th.tensor([math.pi], dtype=th.float64))[0],
        th.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=th.float64),
        atol=1e-15,
        rtol=0,
    )
    theta = th.linspace(0, 4 * math.pi, 7, dtype=th.float64)
    ideal = rotation_blocks(theta).to(th.complex128)
    th.testing.assert_close(mzi_blocks(theta), ideal)  # mesh.py: with eps = 0 the physical MZI is R
    th.testing.assert_close(mzi_blocks(theta, th.zeros(7), th.zeros(7)), ideal)
    off = mzi_blocks(theta, th.full((7,), 0.05), None)
    assert not th.allclose(off, ideal) and th.allclose(off @ off.conj().mT, th.eye(2, dtype=th.complex128))


def test_every_way_of_building_a_mesh_gives_the_same_matrix():
    from sb3_photonic_snn.photonics.mesh import apply_mesh

    # two modes: one MZI, the mesh is its block
    block = rotation_blocks(th.tensor([0.7], dtype=th.float64))
    th.testing.assert_close(mesh_matrix(MeshLayout.rectangular(2), block), block[0])
    for modes in (3, 6):
        layout = MeshLayout.rectangular(modes)
        phases = th.as_tensor(np.random.default_rng(modes).uniform(0, 4 * math.pi, layout.n_mzis))
        dense = mesh_matrix(layout, rotation_blocks(phases))  # one matrix per column
        eye = th.eye(modes, dtype=th.float64)
        th.testing.assert_close(apply_mesh(layout, rotation_blocks(phases), eye), dense)  # in place
        assert th.equal(eye, th.eye(modes, dtype=th.float64))  # the input state is left as it was
        grad = phases.clone().requires_grad_(True)
        th.testing.assert_close(apply_mesh(layout, rotation_blocks(grad), eye), dense)  # out of place
        physical = mzi_blocks(phases)
        th.testing.assert_close(apply_mesh(layout, physical, eye), dense.to(th.complex128))  # cast state


def test_topology_split_ideal_matrix_checks_and_the_smallest_size():
    topo = Topology.build("paper", 2)
    parts, atten = topo.split(th.arange(5.0))
    assert [p.tolist() for p in parts] == [[0.0, 1.0, 2.0]] and atten.tolist() == [3.0, 4.0]
    svd = Topology.build("svd", 2)
    parts, atten = svd.split(th.arange(4.0))
    assert [p.tolist() for p in parts] == [[0.0], [1.0]] and atten.tolist() == [2.0, 3.0]
    # svd n=2 by hand: W = R(b/2) diag(cos(c/2), cos(d/2)) R(a/2)
    a, b, c, d = (th.tensor(x, dtype=th.float64) for x in (0.4, 1.1, 0.6, 2.0))
    by_hand = rotation_blocks(b) @ th.diag(th.cos(th.stack([c, d]) / 2)) @ rotation_blocks(a)
    th.testing.assert_close(svd.ideal_matrix(th.stack([a, b, c, d])), by_hand)
    with pytest.raises(ValueError, match="expected 5 phases"):
        topo.ideal_matrix(th.zeros(4, dtype=th.float64))
    for n in (2.0, np.int64(1)):
        with pytest.raises(ValueError, match="n must be an int >= 2"):
            Topology.build("paper", n)


def test_heater_positions_by_hand_on_the_smallest_meshes():
    """x: the column, y: 2 top + 1; the paper topology's attenuators after its mesh, the svd's between its
    two meshes; heaters one y-pitch of 2 apart in a column are neighbours (here: the attenuators)."""
    paper = Topology.build("paper", 2)
    assert paper.control_positions.tolist() == [[0, 1], [1, 3], [2, 1], [4.5, 1], [4.5, 3]]
    svd = Topology.build("svd", 2)
    assert svd.control_positions.tolist() == [[0, 1], [2, 1], [1.5, 1], [1.5, 3]]
    for topo in (paper, svd):
        nb = topo.neighbour_matrix()
        k = topo.n_mesh_controls
        assert nb[k, k + 1] == nb[k + 1, k] == 1 and nb.sum() == 2


def test_clements_by_hand_on_two_modes():
    # a rotation R(0.3) is one MZI at theta = 0.6; the reflection diag(1, -1) is R(pi) = -I after the
    # signs (-1, 1), at either end: theta = 2 pi
    rot = rotation_blocks(th.tensor(0.6, dtype=th.float64)).numpy()
    phases, signs = clements_decompose(rot)
    assert phases == pytest.approx([0.6]) and signs.tolist() == [1.0, 1.0]
    for signs_at in ("output", "input"):
        phases, signs = clements_decompose(np.diag([1.0, -1.0]), signs_at=signs_at)
        assert phases == pytest.approx([2 * math.pi]) and signs.tolist() == [-1.0, 1.0]
    o = ortho_group.rvs(3, random_state=0)  # signs (1, 1, -1): the two ends give other phases
    assert not np.allclose(clements_decompose(o, signs_at="input")[0], clements_decompose(o)[0])
    for default, explicit in zip(
        clements_decompose(o), clements_decompose(o, signs_at="output"), strict=True
    ):
        np.testing.assert_array_equal(default, explicit)


@pytest.mark.parametrize("n", [2, 3, 5])
@pytest.mark.parametrize("signs_at", ["output", "input"])
def test_clements_reconstructs_small_and_odd_sizes(n, signs_at):
    o = ortho_group.rvs(n, random_state=n) if n > 2 else np.array([[0.6, 0.8], [0.8, -0.6]])
    phases, signs = clements_decompose(o, signs_at=signs_at)
    assert np.all((phases >= 0) & (phases < 4 * math.pi))
    m = mesh_matrix(MeshLayout.rectangular(n), rotation_blocks(th.as_tensor(phases))).numpy()
    rebuilt = np.diag(signs) @ m if signs_at == "output" else m @ np.diag(signs)
    np.testing.assert_allclose(rebuilt, o, atol=1e-12)


def test_clements_refuses_what_it_cannot_decompose():
    for matrix, says in (
        (np.eye(3), "signs_at"),
        (np.ones((3, 3)), "orthogonal"),
        (np.eye(3)[:2], "orthogonal"),
        (np.eye(2) * (1 + 1e-3), "orthogonal"),
    ):
        with pytest.raises(ValueError, match=says):
            clements_decompose(matrix, signs_at="middle" if says == "signs_at" else "output")


def test_cosine_and_gain_by_hand():
    from sb3_photonic_snn.photonics import fit_gain

    assert cosine_similarity([1.0, 0.0], [1.0, 1.0]) == pytest.approx(1 / math.sqrt(2))
    assert cosine_similarity(np.array([[1.0, 2.0]]), np.array([[-2.0, -4.0]])) == pytest.approx(-1.0)
    assert cosine_similarity(np.zeros(3), np.ones(3)) == 0.0
    assert fit_gain([1.0, 2.0], [2.0, 4.0]) == pytest.approx(2.0)
    assert fit_gain([1.0, 0.0], [3.0, 5.0]) == pytest.approx(3.0)
    assert fit_gain(np.zeros(2), [1.0, 1.0]) == 0.0


def test_program_takes_a_topology_or_its_name_and_checks_the_shape():
    w = np.random.default_rng(0).normal(size=(4, 4))
    by_name, by_topology = program(w, "svd"), program(w, Topology.build("svd", 4))
    np.testing.assert_array_equal(by_name.phases, by_topology.phases)
    assert by_name.gain == pytest.approx(np.linalg.svd(w, compute_uv=False)[0])  # the largest singular value
    assert expressivity_ceiling(w, Topology.build("svd", 4)) == 1.0
    with pytest.raises(ValueError, match=r"target must have shape \(4, 4\)"):
        program(np.ones((3, 3)), Topology.build("svd", 4))


def test_a_float32_target_is_programmed_in_double_precision():
    """The actor's weights are float32: programming works on their float64 value, so the phases are
    those of the float64 copy (an SVD in float32 would move them by about 1e-6)."""
    w = np.random.default_rng(0).normal(size=(6, 6)).astype(np.float32)
    for topology in ("svd", "paper"):
        single = program(w, topology, restarts=1, iterations=20)
        double = program(w.astype(np.float64), topology, restarts=1, iterations=20)
        np.testing.assert_allclose(single.phases, double.phases, rtol=0, atol=1e-12)
        assert single.gain == pytest.approx(double.gain, rel=1e-12)


@pytest.mark.heavy
def test_paper_fit_defaults_spelt_out_and_its_seed_repeats():
    """fit_paper's signature: 3 restarts, seed 0, brightness 0.02; program passes its fit settings on;
    the ceiling is the fit without the brightness term."""
    from sb3_photonic_snn.photonics.programming import fit_paper

    w = np.random.default_rng(3).normal(size=(5, 5))  # a target where one restart more or fewer differs
    default = fit_paper(w, 5, iterations=30)
    np.testing.assert_array_equal(
        default[0], fit_paper(w, 5, restarts=3, iterations=30, seed=0, brightness=0.02)[0]
    )
    assert default[2] == fit_paper(w, 5, restarts=3, iterations=30, seed=0, brightness=0.02)[2]
    assert (
        default[2]
        != fit_paper(w, 5, restarts=4, iterations=30)[2]
        != fit_paper(w, 5, restarts=2, iterations=30)[2]
    )
    w = np.random.default_rng(0).normal(size=(4, 4))
    fitted = program(w, "paper", iterations=3).cosine
    assert fitted == pytest.approx(fit_paper(w, 4, iterations=3)[2], abs=0.02)
    assert fitted != program(w, "paper", iterations=40).cosine
    ceiling = expressivity_ceiling(w, "paper", iterations=40)
    assert ceiling == fit_paper(w, 4, iterations=40, brightness=0.0)[2]
    brighter = expressivity_ceiling(w, "paper", iterations=40, brightness=0.5)
    assert brighter == fit_paper(w, 4, iterations=40, brightness=0.5)[2] != ceiling


def test_a_masked_fit_gives_a_row_without_entries_no_scale():
    from sb3_photonic_snn.photonics.programming import fit_paper

    w = np.random.default_rng(2).normal(size=(3, 3))
    mask = np.ones((3, 3), dtype=bool)
    mask[2] = False
    o, d, cos = fit_paper(w, 3, mask=mask, iterations=60)
    assert d[2] == 0.0 and cos == pytest.approx(1.0, abs=1e-4)  # two rows of an orthogonal 4x4: reachable
    np.testing.assert_allclose(o @ o.T, np.eye(4), atol=1e-12)
