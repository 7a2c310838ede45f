"""The evaluate command's ``report.md``, section by section, from its ``report.json`` content."""

from __future__ import annotations

from typing import Any

import numpy as np

PAPER_TOPS_PER_W = 1.39


def markdown(r: dict[str, Any]) -> str:
    sections = [
        _header,
        _rewards,
        _deviations,
        _layer_error,
        _mapping,
        _layers,
        _training,
        _compared,
        _energy,
        _per_inference,
    ]
    return "\n".join(line for section in sections for line in section(r))


def _row(label: str, d: dict[str, float]) -> str:
    return f"| {label} | {d['mean_pct']:.2f} | {d['p95_pct']:.2f} | {d['max_pct']:.2f} |"


def _header(r: dict[str, Any]) -> list[str]:
    return [
        f"# Hardware vs software: {r['env']}",
        "",
        f"Model `{r['model']}`; {r['episodes']} deterministic episodes; {r['states']} states.",
        "",
        *_chip(r),
    ]


def _chip(r: dict[str, Any]) -> list[str]:
    """Which chip the hardware rows were measured on (reports written before it was recorded: none)."""
    if "chip" not in r:
        return []
    chip = r["chip"]
    fields = ", ".join(f"{k} {v}" for k, v in chip["backend"].items())
    reads = chip.get("live_reads", 1)
    averaged = f"; the live chip averages {reads} readouts per forward" if reads > 1 else ""
    return [f"Chip: {chip['source']} ({fields}); modes run: {', '.join(chip['modes'])}{averaged}.", ""]


def _rewards(r: dict[str, Any]) -> list[str]:
    sw = r["software_reward"]
    lines = [
        "## Reward",
        "",
        "| path | mean | std | episode length (mean) | falls |",
        "|---|---|---|---|---|",
    ]
    lines.append(_reward_row("software", sw))
    lines += [_reward_row(f"hardware ({m})", v["reward"]) for m, v in r["hardware"].items()]
    return [*lines, "", "![rewards](rewards.png)", ""]


def _reward_row(label: str, d: dict[str, Any]) -> str:
    """A reward row; episode lengths and falls (episodes ended before the time limit) where recorded."""
    lengths = d.get("lengths")
    length = f"{np.mean(lengths):.0f}" if lengths else "-"
    falls = d.get("falls")
    falls = "-" if falls is None else f"{falls} of {len(lengths)}"
    return f"| {label} | {d['mean']:.1f} | {d['std']:.1f} | {length} | {falls} |"


def _deviations(r: dict[str, Any]) -> list[str]:
    lines = ["## Action deviation (% of the action range)", ""]
    if "hardware_vs_twin" in r:
        t = r["hardware_vs_twin"]
        lines += [
            "**Hardware vs software twin (the paper's metric):** the deployed network with the chip in the "
            "loop (live) against the same network computed with the calibrated equivalent matrix (static): "
            f"{t['mean_pct']:.2f} % mean, {t['p95_pct']:.2f} % p95, {t['max_pct']:.2f} % max; "
            f"a spike differs on {100 * t['spike_flip_fraction']:.1f} % of the {t['n_states']} states "
            f"{t.get('states', '')}.",
            "",
        ]
    if "software_path" in r:
        lines += [f"**The software path** is {r['software_path']}.", ""]
    lines += ["| comparison | mean | p95 | max |", "|---|---|---|---|"]
    if "hardware_vs_twin" in r:
        lines.append(_row("hardware (live) vs its software twin (the paper's metric)", r["hardware_vs_twin"]))
    lines += [
        _row(f"hardware ({m}) vs the model's software L2 (stale after fine-tuning)", v["action_deviation"])
        for m, v in r["hardware"].items()
    ]
    return [*lines, "", "![action deviation](action_deviation.png)", ""]


def _layer_error(r: dict[str, Any]) -> list[str]:
    lines = ["## MZI-layer output error", ""]
    for m, v in r["hardware"].items():
        e = v["layer_error"]
        lines.append(
            f"- {m}: normal fit mean {e['mean']:.4f}, std {e['std']:.4f} "
            "(per channel, normalized by its range)"
        )
    return [*lines, "", "![error histogram](layer_error.png)", "", "![channels](channels.png)", ""]


def _mapping(r: dict[str, Any]) -> list[str]:
    c = r["calibration"]
    return [
        "## Mapping",
        "",
        f"Cosine similarity {c['cosine']:.4f} after {c['n_measurements']} measurements.",
        "",
        "![similarity](similarity.png)",
        "",
    ]


def _layers(r: dict[str, Any]) -> list[str]:
    """The layers on chips besides the MZI layer, and the share of the actor's multiply-accumulates on
    chips (reports written before these were recorded: none)."""
    if "chip_mac_fraction" not in r:
        return []
    lines = [
        "## Layers on chips",
        "",
        f"{100 * r['chip_mac_fraction']:.1f} % of the actor's multiply-accumulates per inference run on "
        "chips (L1 and the output layer once per inference, each hidden-to-hidden layer T times).",
        "",
    ]
    others = r.get("chip_layers") or []
    if not others:
        return [*lines, "Only the MZI layer runs on a chip.", ""]
    lines += [
        "| layer | shape (out x in) | chips | cosine | ceiling | measurements | power (W) | TOPS/W |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for layer in others:
        c, e = layer["calibration"], layer.get("energy_estimate")
        ceiling = "-" if c.get("ceiling") is None else f"{c['ceiling']:.4f}"
        power = "-" if e is None else f"{e['power_w']['total_w']:.2f}"
        tops_w = "-" if e is None else f"{e['tops_per_w']:.2f}"
        b = layer["backend"]
        tiles = e is not None and "tiles" in e
        chips = (
            f"{e['tiles']} tiles of {b.get('tile_n')}x{b.get('tile_n')}" if tiles else b.get("backend", "?")
        )
        shape = "x".join(str(n) for n in layer["shape"])
        lines.append(
            f"| {layer['layer']} | {shape} | {chips} | {c['cosine']:.4f} | {ceiling} | "
            f"{c['n_measurements']} | {power} | {tops_w} |"
        )
    energies = [
        r["energy_estimate"],
        *(layer["energy_estimate"] for layer in others if "energy_estimate" in layer),
    ]
    power = sum(e["power_w"]["total_w"] for e in energies)
    tops = sum(e["throughput_tops"] for e in energies)
    return [
        *lines,
        "",
        f"Every chip of the actor together (the MZI layer's in the energy table below): {power:.2f} W, "
        f"{tops:.2f} TOPS at peak, {tops / power:.2f} TOPS/W (model estimates).",
        "",
    ]


def _training(r: dict[str, Any]) -> list[str]:
    if not r.get("training_curve"):
        return []
    return [
        "## Training",
        "",
        "The run's training episodes and evaluations:",
        "",
        "![training](training_curve.png)",
        "",
    ]


def _compared(r: dict[str, Any]) -> list[str]:
    if "compare" not in r:
        return []
    cmp = r["compare"]
    d = cmp["action_deviation_vs_this_model"]
    return [
        "## Compared model",
        "",
        f"`{cmp['model']}`: reward {cmp['reward']['mean']:.1f} +- "
        f"{cmp['reward']['std']:.1f}; action deviation vs this model {d['mean_pct']:.2f}% mean.",
        "",
    ]


def _heater_rows(h: dict[str, Any] | None) -> list[str]:
    if h is None:
        return ["| heaters | the energy model's assumed mean (the backend reports no heater power) |"]
    n = len(h["per_control_mw"])
    return [
        f"| heaters, as programmed | {h['programmed_w']:.3f} W over {n} controls "
        f"({1e3 * h['programmed_w'] / n:.1f} mW mean, P_pi {h['p_pi_mw']:g} mW; `heaters.png`) |",
        f"| heaters, naive expectation | {h['naive_expectation_w']:.3f} W (offsets uniform over a period, "
        f"no equivalent settings used): programmed is {h['below_naive_pct']:.0f}% below |",
    ]


def _energy(r: dict[str, Any]) -> list[str]:
    e = r["energy_estimate"]
    p = e["power_w"]
    return [
        "## Energy and latency (model estimates, not measurements)",
        "",
        "| quantity | estimate |",
        "|---|---|",
        f"| throughput | {e['throughput_tops']:.2f} TOPS |",
        f"| power | {p['total_w']:.2f} W (heaters {p['heaters_w']:.2f}, laser {p['laser_w']:.2f}, "
        f"modulators {p['modulators_w']:.2f}, detectors {p['detectors_tia_w']:.2f}, "
        f"DAC/ADC {p['dac_adc_w']:.2f}) |",
        *_heater_rows(r.get("heaters")),
        f"| efficiency | {e['tops_per_w']:.2f} TOPS/W (the paper's chip: {PAPER_TOPS_PER_W}) |",
        f"| density | {e['tops_per_mm2']:.3f} TOPS/mm^2 |",
        f"| latency | {e['latency_ps']['total']:.0f} ps through the optical layer |",
        *_tile_rows(e),
        "",
    ]


def _per_inference(r: dict[str, Any]) -> list[str]:
    """The whole actor per inference: energy by part, the chips' time, the whole system's TOPS/W beside
    the paper's chip-only figure, and the same actor's measured time on this CPU."""
    a = r.get("actor_per_inference")
    if a is None:
        return []
    e = a["energy_nj"]
    rows = [
        f"| {layer['layer']} | {'chips' if layer['on_chip'] else 'software'} | "
        f"{layer['chip_nj']:.3f} | {layer['digital_nj']:.3f} |"
        for layer in a["layers"]
    ]
    tops = a["tops_per_w_whole_system"]
    return [
        f"## The whole actor per inference (model estimates; digital ops at {a['digital_source']})",
        "",
        "| layer | where | chips (nJ) | digital (nJ) |",
        "|---|---|---|---|",
        *rows,
        f"| LIF updates | digital | - | {e['lif']:.3f} |",
        f"| input normalization and encoding | digital | - | {e['normalization'] + e['encoding']:.3f} |",
        f"| **total** | | {e['chips']:.3f} | {e['total'] - e['chips']:.3f} |",
        "",
        f"{e['total']:.2f} nJ per inference ({a['ops']} ops): {tops:.3f} TOPS/W for the whole system, "
        f"against {PAPER_TOPS_PER_W} TOPS/W for the paper's chip alone. The chips are busy "
        f"{a['chip_time_ns']:.2f} ns per inference; the same actor in software takes "
        f"{a['cpu_us_measured']:.0f} us per inference on this CPU (measured, `predict` on one observation).",
        *_accelerator(a),
        "",
    ]


def _accelerator(a: dict[str, Any]) -> list[str]:
    """The same ops on a published digital accelerator at its peak efficiency (cited, not measured)."""
    acc = a.get("accelerator")
    if acc is None:  # a report written before the figure was added
        return []
    return [
        f"The same {a['ops']} ops on a {acc['name']} at its peak {acc['tops_per_w']:.2f} TOPS/W: "
        f"{acc['nj_same_ops']:.2f} nJ ({acc['source']}; cited, not measured).",
    ]


def _tile_rows(e: dict[str, Any]) -> list[str]:
    """A tiled layer's rows: its tiles and chips, and the latency of one forward through all tiles."""
    if "tiles" not in e:
        return []
    how = (
        f"one chip reprogrammed per tile, {1e6 * e['reprogram_s']:.0f} us each"
        if "duty" in e
        else "a chip each"
    )
    rows = [
        f"| tiles | {e['tiles']} ({how}; {e['chips']} chip(s) counted above) |",
        f"| latency per forward | {1e9 * e['latency_per_forward_s']:.2f} ns through all tiles |",
    ]
    if "duty" in e:
        rows.append(f"| duty | {100 * e['duty']:.4f} % of the time computing (the rest reprogramming) |")
    return rows
