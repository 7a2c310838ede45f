"""Command line: hardware-vs-software evaluation report of a trained model.

    python -m sb3_photonic_snn.evaluate --model PATH [--env ENV] [--episodes 10] [--states 1000] \
        [--hardware static|live|both] [--compare MODEL2] --out DIR

Writes ``report.md``, ``report.json`` and PNGs to DIR.  The chip is the one the model was saved on: a
simulated chip is rebuilt from the file; a lab's chip is reattached with ``--backend module:factory``, and
without it only the saved hardware-equivalent matrix runs (static mode, said so in the report).  A model
without a calibration (a plain ``PhotonicSNNTD3.save`` file) is mapped first, onto ``--backend`` or else
onto a simulated chip (``--topology``, ``--preset``), and the report says which.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_photonic_snn.cli.common import (
    BACKEND_HELP,
    add_remote_flags,
    add_version,
    check_env_id,
    load_model,
    recorded,
    remote_kwargs,
    run_cli,
    writable_folder,
)
from sb3_photonic_snn.cli.config import ConfigError
from sb3_photonic_snn.cli.report import markdown
from sb3_photonic_snn.mzi_layers import HARDWARE_MODES
from sb3_photonic_snn.photonics import (
    PRESETS,
    TOPOLOGIES,
    EnergySpec,
    SimulatedChip,
    TiledChip,
    describe_backend,
    estimate,
    tiled_estimate,
)
from sb3_photonic_snn.pipeline.chips import chip_from_flag
from sb3_photonic_snn.td3 import PhotonicSNNTD3


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m sb3_photonic_snn.evaluate", description=__doc__.split("\n")[0]
    )
    add_version(p)
    add_remote_flags(p)
    p.add_argument("--model", required=True, help="model zip")
    p.add_argument("--env", default=None, help="env id (default: the one the model was trained on)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--states", type=int, default=1000)
    p.add_argument("--hardware", default="both", choices=[*HARDWARE_MODES, "both"])
    p.add_argument("--compare", default=None, help="a second model zip to compare with")
    p.add_argument("--device", default="auto", help="torch device of the networks (auto, cpu, cuda ...)")
    p.add_argument("--out", required=True)
    p.add_argument("--backend", default=None, metavar="MODULE:FACTORY", help=BACKEND_HELP)
    p.add_argument("--topology", default="paper", choices=TOPOLOGIES, help="for a model without calibration")
    p.add_argument("--preset", default="typical", choices=PRESETS, help="for a model without calibration")
    p.add_argument("--iterations", type=int, default=2000, help="SPGD iterations when mapping here")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--live-reads",
        type=int,
        default=None,
        metavar="R",
        help="readouts the live chip averages per forward (default: the model's, 1 unless trained with more)",
    )
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="load with SB3's unpickling loader (default: without, from the file's JSON description)",
    )
    p.add_argument("--safe", action="store_true", help="the default now: kept for old command lines")
    return p.parse_args(argv)


def resolve_env(model: PhotonicSNNTD3, env_arg: str | None) -> str:
    env_id = env_arg or model.env_id
    if env_id is None:
        raise ConfigError("the model does not record its env id: pass --env")
    check_env_id(env_id)
    if model.env_id is not None and env_arg is not None and env_arg != model.env_id:
        raise ConfigError(f"the model was trained on {model.env_id}, not {env_arg}")
    env = gym.make(env_id)
    if (
        env.observation_space.shape != model.observation_space.shape
        or env.action_space.shape != model.action_space.shape
    ):
        raise ConfigError(f"the model's spaces do not match {env_id}: it was trained for a different env")
    return env_id


def attach_chip(model: PhotonicSNNTD3, backend: Any, args: argparse.Namespace) -> dict[str, Any]:
    """Put the model on a chip for the report and say which: the backend it was saved on (rebuilt when
    simulated, else ``--backend``), none (the saved hardware-equivalent matrix, static mode only), or,
    for a model never mapped, ``--backend`` or a simulated chip mapped here.  Never a simulated chip in
    place of a saved one.  Returns the report's ``chip`` record (``source``, ``backend``, ``modes``)."""
    modes = list(HARDWARE_MODES) if args.hardware == "both" else [args.hardware]
    if model.calibration is None:
        if not model.spiking_policy.has_mzi_layer:
            raise ConfigError("the model has no hidden-to-hidden layer: nothing runs on the chip")
        source = "--backend, mapped here (the model had no calibration)"
        if backend is None:
            n = model.policy.actor.mzi_shape[0]
            backend = SimulatedChip(args.topology, n, args.preset, seed=args.seed)
            source = (
                f"a simulated {args.topology}/{args.preset} chip, mapped here (the model had no calibration)"
            )
        print(f"the model has no calibration: mapping it onto {backend!r} now")
        model.map_to_chip(backend, iterations=args.iterations, seed=args.seed)
    elif model.backend is None:
        name = model.calibration.backend.get("backend", "custom")
        source = f"none: the saved hardware-equivalent matrix of its {name!r} chip"
        modes = _static_only(
            args,
            f"the model was mapped on a {name!r} backend, which this command cannot rebuild: pass "
            "--backend module:factory to run it live, or --hardware static for the saved matrix",
            f"no --backend: the model was mapped on a {name!r} chip; reporting the saved "
            "hardware-equivalent matrix in static mode only (pass --backend module:factory for live)",
        )
    else:
        source = "--backend" if backend is not None else "the simulated chip saved with the model"
    if getattr(model.backend, "static_only", False) and "live" in modes:
        modes = _static_only(
            args,
            f"{model.backend!r} runs in static mode only: use --hardware static",
            f"{model.backend!r} runs in static mode only: reporting static mode",
        )
    described = describe_backend(model.backend) if model.backend is not None else model.calibration.backend
    return {"source": source, "backend": _identity(described), "modes": modes}


def _static_only(args: argparse.Namespace, refusal: str, line: str) -> list[str]:
    """Static mode only: ``--hardware live`` is refused with ``refusal``; otherwise ``line`` says so."""
    if args.hardware == "live":
        raise ConfigError(refusal)
    print(line)
    return ["static"]


def _identity(description: dict[str, Any]) -> dict[str, Any]:
    """A backend description without its long arrays (a simulated chip's offsets and config)."""
    return {k: v for k, v in description.items() if not isinstance(v, list | dict)}


SOFTWARE_PATH = (
    "the model's own software layers: each layer on a chip as it was when it was mapped, the others as "
    "fine-tuned with the chip in the loop, so after hybrid fine-tuning it is no network that was trained "
    "as a whole (its reward and deviations say how far the chip's fine-tuning moved the policy)"
)


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    from sb3_photonic_snn.evaluation import DEPLOYED_STATES, deployed_states, hardware_vs_twin

    if args.episodes < 1 or args.states < 1:
        raise ConfigError("--episodes and --states must be >= 1")
    if args.live_reads is not None and args.live_reads < 1:
        raise ConfigError(f"--live-reads must be >= 1, got {args.live_reads}")
    backend = chip_from_flag(args.backend, **remote_kwargs(args))
    model = load_model(args.model, safe=not args.trust_pickle, backend=backend, device=args.device)
    env_id = resolve_env(model, args.env)
    out = writable_folder(args.out)  # after the model loads: a failed load leaves no folder behind
    chip = attach_chip(model, backend, args)
    if args.live_reads is not None:
        model.live_reads = args.live_reads
    chip["live_reads"] = model.live_reads
    states = deployed_states(model, env_id, args.states, seed=args.seed)  # every metric's states
    modes = chip["modes"]
    print(f"hardware modes: {' and '.join(modes)} (--hardware {args.hardware}; the chip: {chip['source']})")
    report: dict[str, Any] = {
        "model": args.model,
        "env": env_id,
        "states": len(states),
        "states_visited_by": DEPLOYED_STATES,
        "software_path": SOFTWARE_PATH,
        "episodes": args.episodes,
        "chip": chip,
        "calibration": model.calibration.summary(),
    }
    actions: dict[str, np.ndarray] = {}
    report["hardware"] = {}
    for mode in modes:
        report["hardware"][mode], report["software_reward"], actions[mode] = _on_chip(
            model, mode, env_id, states, args, out if mode == modes[0] else None
        )
    report.update(_chip_layers(model))
    if len(actions) == 2:
        report["hardware_vs_twin"] = {  # the paper's metric, as paper_metric defines it
            **hardware_vs_twin(model, states),
            "states": DEPLOYED_STATES,
            "seed": args.seed,
        }
    if args.compare:
        report["compare"] = _compare(model, args.compare, env_id, states, args)
    report.update(_energy(model.hardware.mzi, out))
    report["actor_per_inference"] = actor_energy(model, states[:1])
    report["training_curve"] = _training_curve(Path(args.model).parent, out)
    _summary_plots(report, model, out)
    written = recorded(report, out, ("model", "training_curve"))  # relative to the report folder
    (out / "report.json").write_text(json.dumps(written, indent=1, default=float))
    (out / "report.md").write_text(markdown(written))
    return report


def _training_curve(run: Path, out: Path) -> str | None:
    """The training reward of the run the model came from (its folder's monitor files), if any."""
    from sb3_photonic_snn.cli.figures import training_curve

    try:
        return str(training_curve(run, out / "training_curve.png"))
    except ConfigError:  # a model file outside a run folder
        return None


def _energy(slot: Any, out: Path | None) -> dict[str, Any]:
    """The energy estimate of one layer's chips with their programmed heater power, and that power per
    control beside the naive expectation (offsets uniform over a period, no use of the symmetries) when
    the backend reports its heaters (else the energy model's assumed mean); the heater histogram goes
    to ``out`` when given.  A chip that averages readouts (``model.live_reads``) pays for each of them."""
    from sb3_photonic_snn.cli import plots
    from sb3_photonic_snn.photonics.heater_power import naive_heater_power_w

    chip = slot.backend
    tiled = isinstance(chip, TiledChip)
    tiles = chip.n_tiles if tiled else 1
    n = chip.tile_n if tiled else slot.actor.layer_shape(slot.index)[0]
    spec = EnergySpec(n=n, n_heaters=len(slot.calibration.voltages) // tiles)
    reads = slot.model.live_reads

    def figure(heater_w: float | None = None) -> dict[str, Any]:
        if tiled:
            return tiled_estimate(spec, tiles, chip.reprogram, chip.reprogram_s, heater_w, reads)
        return estimate(spec, heater_w, reads)

    try:
        per_control = chip.heater_powers_w()
        config = chip.chips[0].config if tiled else chip.config
    except AttributeError:  # no chip, or one that reports no heaters
        return {"energy_estimate": figure()}
    programmed, naive = float(per_control.sum()), naive_heater_power_w(config, chip.n_controls)
    heaters = {
        "programmed_w": programmed,
        "naive_expectation_w": naive,
        "below_naive_pct": 100 * (1 - programmed / naive),
        "p_pi_mw": config.p_pi_mw,
        "per_control_mw": (1e3 * per_control).tolist(),
    }
    if out is not None:
        plots.heater_histogram(per_control * 1e3, naive * 1e3 / chip.n_controls, out / "heaters.png")
    return {"energy_estimate": figure(programmed), "heaters": heaters}


def actor_energy(model: PhotonicSNNTD3, obs: np.ndarray) -> dict[str, Any]:
    """The whole actor per inference: every layer, on its chips or in software, the LIF updates, the
    input normalization and encoding (``photonics.energy.actor_inference``), and the same actor's time per
    inference on this CPU, every layer in software, measured (the median of 200 ``predict`` calls on one
    observation)."""
    import time

    from sb3_photonic_snn.photonics.energy import LayerLoad, actor_inference

    actor = model.spiking_policy.actor
    macs, last, T = actor.layer_macs(), actor.n_layers - 1, actor.time_steps
    mapped = {slot.index: slot for slot in model.hardware.mapped() if slot.backend is not None}
    layers = [
        LayerLoad(
            name=model.hardware.slot(i).name,
            macs=macs[i],
            outputs=actor.layer_shape(i)[0],
            vectors=T if 0 < i < last else 1,
            chip=_energy(mapped[i], None)["energy_estimate"] if i in mapped else None,
        )
        for i in range(actor.n_layers)
    ]
    encoder = getattr(actor.encoder, "out_dim", 0) * 3  # a population encoder: (x - c), square, exp each
    normalized = actor.features_dim if actor.obs_norm else 0
    figures = actor_inference(layers, sum(actor.net_arch) * T, normalized, encoder)
    times = []
    with model.software_path(keep_phase_layer=False):  # the same actor, every layer on the CPU
        for _ in range(200):
            t0 = time.perf_counter()
            model.predict(obs, deterministic=True)
            times.append(time.perf_counter() - t0)
    figures["cpu_us_measured"] = 1e6 * float(np.median(times))
    return figures


def _chip_layers(model: PhotonicSNNTD3) -> dict[str, Any]:
    """The layers on chips besides the MZI layer (each: shape, mapping, chips, energy) and the fraction
    of the actor's multiply-accumulates per inference done on chips."""
    layers = []
    for slot in model.hardware.mapped():
        if slot.is_mzi:
            continue
        cal = slot.calibration
        backend = describe_backend(slot.backend) if slot.backend is not None else cal.backend
        layers.append(
            {
                "layer": slot.name,
                "shape": list(slot.actor.layer_shape(slot.index)),
                "calibration": cal.summary(),
                "backend": _identity(backend),
                **(_energy(slot, None) if slot.backend is not None else {}),
            }
        )
    return {"chip_layers": layers, "chip_mac_fraction": model.hardware.chip_fraction()}


def _on_chip(
    model: PhotonicSNNTD3, mode: str, env_id: str, states: np.ndarray, args: argparse.Namespace, plot_to
) -> tuple[dict[str, Any], dict[str, Any], np.ndarray]:
    """With the chip installed in ``mode``: the comparison with software, the software reward, and the
    actions on ``states``; the layer-error plots go to ``plot_to`` when it is given."""
    from sb3_photonic_snn.cli import plots
    from sb3_photonic_snn.evaluation import action_deviation, compare_rewards, layer_output_error

    for slot in model.hardware.mapped():  # the MZI layer, and any other layer mapped onto chips
        slot.install(slot.build(mode))
    rewards = compare_rewards(model, env_id, args.episodes, seed=args.seed)
    err = layer_output_error(model, states)
    result = {
        "reward": rewards["hardware"],
        "action_deviation": action_deviation(model, states),
        "layer_error": {"mean": err["mean"], "std": err["std"], "per_channel_std": err["per_channel_std"]},
    }
    if plot_to is not None:
        title = f"MZI-layer output error ({mode})"
        plots.error_histogram(err["errors"], err["mean"], err["std"], plot_to / "layer_error.png", title)
        plots.channel_traces(err["software"], err["hardware"], plot_to / "channels.png")
    return result, rewards["software"], model.predict(states, deterministic=True)[0]


def _compare(
    model: PhotonicSNNTD3, path: str, env_id: str, states: np.ndarray, args: argparse.Namespace
) -> dict[str, Any]:
    from sb3_photonic_snn.evaluation import compare_actions, compare_rewards

    other = load_model(path, safe=not args.trust_pickle, device=args.device)
    resolve_env(other, env_id)
    rewards = compare_rewards(other, env_id, args.episodes, seed=args.seed)
    return {
        "model": path,
        "reward": rewards["hardware" if other.hardware_mode else "software"],
        "action_deviation_vs_this_model": compare_actions(model, other, states),
    }


def _summary_plots(report: dict[str, Any], model: PhotonicSNNTD3, out: Path) -> None:
    from sb3_photonic_snn.cli import plots

    software, per_mode = report["software_reward"], report["hardware"]
    bars = {"software": (software["mean"], software["std"])}
    bars.update({f"hardware ({m})": (v["reward"]["mean"], v["reward"]["std"]) for m, v in per_mode.items()})
    title = f"{report['env']}: {report['episodes']} deterministic episodes"
    plots.reward_bars(bars, out / "rewards.png", title)
    devs = {f"hw ({m}) vs software L2": v["action_deviation"] for m, v in per_mode.items()}
    if "hardware_vs_twin" in report:
        devs = {"hw (live) vs its software twin": report["hardware_vs_twin"], **devs}
    plots.deviation_bars(devs, out / "action_deviation.png")
    cal = model.calibration
    plots.calibration_curve(cal, out / "similarity.png", f"{model.hardware.mzi.name}'s mapping")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    code, report = run_cli(evaluate, args)
    if report is not None:
        print_headline(report, args.out)
    return code


def _falls(reward: dict[str, Any]) -> str:
    """', k of n episodes fell' for an env whose episodes can end before the time limit."""
    falls = reward.get("falls")
    return "" if not falls else f", {falls} of {len(reward['lengths'])} episodes fell"


def print_headline(report: dict[str, Any], out: str) -> None:
    sw = report["software_reward"]
    print(f"software reward {sw['mean']:.1f} +- {sw['std']:.1f}{_falls(sw)}")
    for m, v in report["hardware"].items():
        hw = v["reward"]
        print(
            f"hardware ({m}) reward {hw['mean']:.1f} +- {hw['std']:.1f}{_falls(hw)}; "
            f"action deviation {v['action_deviation']['mean_pct']:.2f}%"
        )
    if "hardware_vs_twin" in report:
        t = report["hardware_vs_twin"]
        print(
            f"hardware vs software twin (the paper's metric): {t['mean_pct']:.2f}% mean, "
            f"{t['p95_pct']:.2f}% p95; spikes differ on {100 * t['spike_flip_fraction']:.1f}% of states"
        )
    print(f"report: {Path(out) / 'report.md'}")


if __name__ == "__main__":
    raise SystemExit(main())
