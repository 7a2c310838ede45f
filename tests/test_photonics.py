"""The chip: mesh exactness, Clements, topologies, non-idealities, the protocol's checks, energy."""

import math

import numpy as np
import pytest
import torch as th
from scipy.stats import ortho_group

from sb3_photonic_snn.photonics import (
    ChipConfig,
    EnergySpec,
    MeshLayout,
    PhotonicBackend,
    SimulatedChip,
    Topology,
    clements_decompose,
    cosine_similarity,
    estimate,
    expressivity_ceiling,
    program,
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


@pytest.mark.parametrize("n", SIZES)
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


def test_photonics_and_calibration_have_no_rl_imports():
    """Every file of photonics/, calibration/ and remote/ (none skipped), read as code, plus a fresh
    interpreter that imports the three packages and must not load any RL module."""
    import pathlib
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
