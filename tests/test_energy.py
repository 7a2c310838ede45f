"""photonics.energy against sums by hand: one chip's energy per operation (estimate) and the whole
actor's energy per inference (actor_inference)."""

import pytest

from sb3_photonic_snn.photonics.energy import DIGITAL_PJ, EnergySpec, LayerLoad, actor_inference, estimate


def test_one_inference_is_each_parts_energy_summed_by_hand():
    chip = {"spec": {"modulation_rate_hz": 1e9}, "reads": 2, "power_w": {"total_w": 2.0}}
    tiles = {**chip, "latency_per_forward_s": 5e-9}  # one forward through reprogrammed tiles
    layers = [
        LayerLoad("L1", macs=100, outputs=5, vectors=1),  # software
        LayerLoad("L2", macs=48, outputs=4, vectors=3, chip=chip),
        LayerLoad("out", macs=8, outputs=2, vectors=1, chip=tiles),
    ]
    got = actor_inference(layers, neuron_steps=10, normalized_inputs=3, encoder_ops=6)
    mac, add = DIGITAL_PJ["fp32_mac"], DIGITAL_PJ["fp32_add"]
    assert (mac, add) == pytest.approx((4.6, 0.9))  # Horowitz, ISSCC 2014: 3.7 + 0.9 pJ, 0.9 pJ
    l2_chip = 2.0 * (2 / 1e9) * 3 * 1e9  # W x (reads / rate) x vectors, in nJ: 12
    out_chip = 2.0 * 5e-9 * 1 * 1e9  # W x one forward: 10
    expected = {
        "chips": l2_chip + out_chip,
        "digital_layers": (100 * mac + 5 * add + 4 * 3 * (mac + add) + 2 * (mac + add)) * 1e-3,
        "lif": 10 * (mac + add) * 1e-3,
        "normalization": 3 * (mac + 2 * add) * 1e-3,
        "encoding": 6 * mac * 1e-3,
    }
    expected["total"] = sum(expected.values())
    assert got["energy_nj"] == pytest.approx(expected)
    assert got["chip_time_ns"] == pytest.approx(2 * 3 + 5)
    assert got["ops"] == 2 * (100 + 48 + 8)
    assert got["tops_per_w_whole_system"] == pytest.approx(312 / (expected["total"] * 1e-9) / 1e12)
    assert [p["on_chip"] for p in got["layers"]] == [False, True, True]
    # the TPU v1 at its peak: 92 TOPS at 40 W busy (Jouppi et al., ISCA 2017), 312 ops by hand
    assert got["accelerator"]["tops_per_w"] == pytest.approx(2.3)
    assert got["accelerator"]["nj_same_ops"] == pytest.approx(312 / 2.3e12 * 1e9)


def test_a_chip_layer_uses_the_chips_own_estimate():
    e = estimate(EnergySpec(), reads=4)  # the paper's chip, four readouts per forward
    got = actor_inference([LayerLoad("L2", macs=256 * 4, outputs=16, vectors=4, chip=e)], neuron_steps=0)
    per_vector_s = 4 / EnergySpec().modulation_rate_hz
    assert got["energy_nj"]["chips"] == pytest.approx(e["power_w"]["total_w"] * per_vector_s * 4 * 1e9)


def test_energy_per_op_is_total_power_over_ops_per_second():
    e = estimate(EnergySpec.preset("paper"))
    ops_per_s = 2 * 16**2 * EnergySpec.preset("paper").modulation_rate_hz
    assert e["throughput_tops"] == pytest.approx(ops_per_s / 1e12)
    assert e["energy_per_op_pj"] == pytest.approx(e["power_w"]["total_w"] / ops_per_s * 1e12)
    assert e["tops_per_w"] == pytest.approx(1.39, abs=0.01)  # the paper's chip
