"""What makes the live chip differ from its software twin: each chip effect switched off in turn, and
readouts averaged per forward.

    python benchmarks/live_noise.py [--model ZIP ...] [--runs DIR ...] [--states 200] [--seed 0] [--deployed]
        [--tag _NAME]

For every fine-tuned hybrid model (``--model`` zips, and the ``<env>.zip`` of every run folder under
``--runs``, e.g. a Fig. 5(b) sweep's ``-f`` folder), it takes the states the train command measures the
metric on (``--states`` of the random-action walk of ``probe_states``, from the run's ``probe_seed``,
else ``--seed``; ``--deployed``: states the chip policy visits) and measures the paper's metric, the
live chip against its software twin (:func:`~sb3_photonic_snn.evaluation.hardware_vs_twin`, % of the
action range), with the model's own chips as simulated (every layer it has on chips); with read noise,
ADC quantization and drift off on all of them (one at a time and all together: what is left is the
twin's own error, the equivalent matrix's measurement); and with ``model.live_reads`` = 2, 4, 8 and 16
readouts averaged per live forward.  Writes ``benchmarks/out/live_noise{TAG}.json`` and ``.png`` (the
metric against the readouts, one line per model).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.evaluation import collect_states, hardware_vs_twin
from sb3_photonic_snn.photonics import PhotonicBackend, SimulatedChip, TiledChip
from sb3_photonic_snn.pipeline.hybrid import probe_states

CHANGES = {
    "as simulated": {},
    "no read noise": {"detector_noise": 0.0},
    "no ADC quantization": {"adc_bits": None},
    "no drift": {"drift_std": 0.0},
    "none of the three": {"detector_noise": 0.0, "adc_bits": None, "drift_std": 0.0},
}
READS = (2, 4, 8, 16)


def changed(backend: PhotonicBackend, changes: dict[str, Any]) -> PhotonicBackend:
    """The same simulated chip (or tiles of them), in its present state, with ``changes`` to its config."""
    desc = backend.describe()

    def one(d: dict[str, Any]) -> SimulatedChip:
        return SimulatedChip.from_description({**d, "config": {**d["config"], **changes}})

    return TiledChip.from_description(desc, one) if desc["backend"] == "TiledChip" else one(desc)


def one_model(path: Path, args: argparse.Namespace) -> dict[str, Any]:
    model = PhotonicSNNTD3.load(path)
    if model.hardware_mode != "static":
        raise SystemExit(f"{path} is in mode {model.hardware_mode!r}; this needs a static-mode model")
    summary = path.parent / "summary.json"
    seed = json.loads(summary.read_text()).get("probe_seed", args.seed) if summary.is_file() else args.seed
    if args.deployed:
        states = collect_states(model, model.env_id, args.states, seed=seed, deployed=True)
    else:
        states = probe_states(model.env_id, seed, args.states)
    slots = model.hardware.mapped()  # every layer on chips (the MZI layer's alone for the paper's actor)
    chips = [s.backend for s in slots]
    rows = {}
    for name, changes in CHANGES.items():
        for slot, chip in zip(slots, chips, strict=True):
            slot.backend = changed(chip, changes)
        rows[name] = hardware_vs_twin(model, states)
    for slot, chip in zip(slots, chips, strict=True):
        slot.backend = chip
    chip = model.backend
    for reads in READS:
        model.live_reads = reads
        rows[f"{reads} readouts averaged"] = hardware_vs_twin(model, states)
    shape = model.spiking_policy.actor.mzi_shape
    layers = [s.name for s in slots]
    return {"model": str(path), "layer": list(shape), "chip": repr(chip), "chip_layers": layers,
            "states_seed": seed, "rows": rows}  # fmt: skip


def plot(results: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    reads = [1, *READS]
    for r in results:
        rows = r["rows"]
        y = [rows["as simulated"]["mean_pct"], *(rows[f"{k} readouts averaged"]["mean_pct"] for k in READS)]
        line = ax.plot(reads, y, marker="o", label=f"{r['layer'][0]}x{r['layer'][1]} on {r['chip']}")
        ax.axhline(rows["none of the three"]["mean_pct"], ls=":", color=line[0].get_color())
    ax.axhline(2.2, color="k", lw=0.8)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("readouts averaged per live forward")
    ax.set_ylabel("hw vs twin, % of the action range")
    ax.set_title("the live chip against its twin (dotted: a noiseless chip)")
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", nargs="*", default=[], help="fine-tuned hybrid model zips")
    p.add_argument("--runs", nargs="*", default=[], help="folders of run folders (each one's <env>.zip)")
    p.add_argument("--states", type=int, default=200, help="the train command's 200 by default")
    p.add_argument("--seed", type=int, default=0, help="the states' seed when the run records none")
    p.add_argument("--deployed", action="store_true", help="states the chip policy visits instead")
    p.add_argument("--tag", default="", help="suffix of the output file names")
    args = p.parse_args()
    th.set_num_threads(1)
    paths = [Path(m) for m in args.model]
    for runs in args.runs:
        found = Path(runs).glob("*/*/*.zip")  # algo/env_N/env.zip, the run's final model
        paths += sorted(z for z in found if z.stem == z.parent.name.rsplit("_", 1)[0])
    if not paths:
        raise SystemExit("no model: pass --model ZIP or --runs DIR")
    results = []
    for path in paths:
        results.append(one_model(path, args))
        print(results[-1]["chip"], results[-1]["layer"], flush=True)
        for name, row in results[-1]["rows"].items():
            flips = row["spike_flip_fraction"]
            print(f"  {name:22s} mean {row['mean_pct']:.2f} %  flips {flips:.3f}", flush=True)
    payload = {"command": " ".join(sys.argv), "args": vars(args), "models": results}
    out = write_json(f"live_noise{args.tag}.json", payload)
    plot(results, out.with_suffix(".png"))
    print(f"wrote {out} and {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
