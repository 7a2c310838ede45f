"""Command line: map a weight matrix onto a chip, simulated or the lab's own.

    python -m sb3_photonic_snn.calibrate --weights W.npy --topology paper --preset typical --out DIR \
        [--iterations N] [--init model|random] [--seed S] [--backend module:factory] [--init-voltages DIR]

Writes ``voltages.csv``, ``result.json``, ``equivalent.npy`` and ``similarity.png`` to DIR; with
``--offsets characterize`` also ``offsets.npy``, the measured table, to pass as ``--offsets`` next time.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sb3_photonic_snn.calibration import (
    ATTEMPTS,
    INITS,
    OBJECTIVES,
    PROBES,
    CalibrationResult,
    CalibrationSettings,
    Characterization,
    characterize_offsets,
    spgd_calibrate,
)
from sb3_photonic_snn.cli.common import (
    BACKEND_HELP,
    INTERRUPTED,
    add_remote_flags,
    add_version,
    remote_kwargs,
    rerun_command,
    run_cli,
    writable_folder,
)
from sb3_photonic_snn.photonics import PRESETS, TOPOLOGIES, SimulatedChip, describe_backend
from sb3_photonic_snn.pipeline.chips import chip_from_flag


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m sb3_photonic_snn.calibrate", description=__doc__.split("\n")[0]
    )
    add_version(p)
    add_remote_flags(p)
    p.add_argument("--weights", required=True, help="target matrix, .npy (out x in), square")
    p.add_argument("--topology", default="paper", choices=TOPOLOGIES)
    p.add_argument("--preset", default="typical", choices=PRESETS, help="simulated chip preset")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--iterations", type=int, default=2000, help="SPGD iterations (default: 2000)")
    p.add_argument("--init", default="model", choices=INITS)
    p.add_argument(
        "--init-voltages",
        default=None,
        metavar="PATH",
        help="start from these voltages (resume): a calibration folder, its voltages.csv, or a .npy",
    )
    p.add_argument("--sweeps", type=int, default=None, help="coordinate sweeps before SPGD")
    p.add_argument(
        "--offsets",
        help="phase-offset table, .npy (rad per control), or 'characterize' to measure one first",
    )
    p.add_argument(
        "--newton", type=int, default=None, help="model Gauss-Newton steps (default 8 with --offsets, else 0)"
    )
    p.add_argument(
        "--probe", default="auto", choices=PROBES, help="auto: hadamard past 16 inputs, else basis"
    )
    p.add_argument("--probe-inputs", help="for --probe data: .npy of real layer inputs (k x in)")
    p.add_argument("--objective", default="cosine", choices=OBJECTIVES)
    p.add_argument(
        "--delta", type=float, default=None, help="perturbation, rad of drive phase (default by init)"
    )
    p.add_argument("--gain", type=float, default=None, help="SPGD step size, rad (default by init)")
    p.add_argument("--tol", type=float, default=None)
    p.add_argument("--reads", type=int, default=16, help="readings averaged into the equivalent matrix")
    p.add_argument("--seed", type=int, default=0, help="seed of the calibration")
    p.add_argument("--chip-seed", type=int, default=0, help="seed of the simulated chip")
    p.add_argument("--backend", default=None, metavar="MODULE:FACTORY", help=BACKEND_HELP)
    args = p.parse_args(argv)
    args.command_line = list(sys.argv[1:] if argv is None else argv)  # for the resume command
    return args


def _start_voltages(path: str, chip: Any) -> np.ndarray:
    """The voltages of ``--init-voltages``: a calibration folder (its ``voltages.csv``), that file, or a
    ``.npy``; one per control of ``chip`` and within its bounds."""
    p = Path(path)
    if p.is_dir():
        p = p / "voltages.csv"
    if not p.is_file():
        raise ValueError(f"--init-voltages: {p} not found")
    if p.suffix == ".npy":
        v = _load_matrix(str(p), "voltages").ravel()
    else:
        try:
            rows = [line.split(",") for line in p.read_text().splitlines()[1:] if line.strip()]
            v = np.array([float(r[1]) for r in rows])
        except (ValueError, IndexError) as err:
            raise ValueError(
                f"--init-voltages: {p} is not a voltages.csv (control, voltage_v): {err}"
            ) from err
    lo, hi = (
        np.broadcast_to(np.asarray(b, dtype=np.float64), (chip.n_controls,)) for b in chip.voltage_bounds
    )
    if v.shape != (chip.n_controls,) or not np.all(np.isfinite(v)) or np.any(v < lo) or np.any(v > hi):
        raise ValueError(
            f"--init-voltages: {p} holds {v.size} voltages; the chip takes {chip.n_controls}, in its bounds"
        )
    return v


def resume_command(command_line: list[str], out: str) -> str:
    """This command again, starting from the voltages an interrupted run saved in ``out``."""
    return rerun_command("calibrate", command_line, {"--init-voltages"}, ["--init-voltages", out])


def _load_matrix(path: str, what: str) -> np.ndarray:
    """A finite real array from a ``.npy`` file; ``.npz`` archives, complex and object arrays refused."""
    if not Path(path).is_file():
        raise ValueError(f"{what} file not found: {path}")
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise ValueError(f"cannot read {what} file {path} as .npy: {err}") from err
    if not isinstance(array, np.ndarray):  # np.load gives an archive for .npz
        array.close()
        raise ValueError(f"{what} file {path} is an .npz archive; save the one array with np.save (.npy)")
    if np.iscomplexobj(array):
        raise ValueError(f"{what} in {path} are complex; the chip realizes real matrices")
    if array.dtype.kind not in "fiub" or not np.all(np.isfinite(array)):
        raise ValueError(f"{what} in {path} must be finite real numbers, got dtype {array.dtype}")
    return array.astype(np.float64)


def _bar(**kwargs: Any) -> Any:
    """A progress bar on stderr: tqdm's on a terminal, one line per tenth of the work otherwise (a log
    file gets no redraws)."""
    return tqdm(file=sys.stderr, **kwargs) if sys.stderr.isatty() else _LogLines(**kwargs)


class _LogLines:
    """tqdm's ``update``/``set_postfix`` for a log file: a line at each tenth of ``total`` and at the end."""

    def __init__(self, total: int, desc: str, unit: str) -> None:
        self.total, self.desc, self.unit = total, desc, unit
        self.n, self.step, self.postfix = 0, max(total // 10, 1), ""
        self.next = self.step

    def set_postfix(self, **fields: Any) -> None:
        self.postfix = ", ".join(f"{k}={v}" for k, v in fields.items())

    def update(self, n: int = 1) -> None:
        self.n += n
        if self.n >= self.next or self.n >= self.total:
            print(
                f"{self.desc}: {self.n}/{self.total} {self.unit} {self.postfix}", file=sys.stderr, flush=True
            )
            self.next = self.n + self.step

    def __enter__(self) -> _LogLines:
        return self

    def __exit__(self, *exc: Any) -> None:
        return None


def _characterize(chip: Any, seed: int) -> Characterization:
    """The in-situ offset table, with a bar over its stages (the fits take a minute or two at N=16)."""
    with _bar(total=2 + ATTEMPTS, desc="characterizing", unit="stage") as bar:

        def progress(stage: str, n_meas: int) -> None:
            bar.set_postfix(done=stage, measurements=n_meas)
            bar.update(1)

        return characterize_offsets(chip, seed=seed, progress=progress)


def _chip(args: argparse.Namespace, w: np.ndarray) -> tuple[Any, str]:
    """The chip to calibrate and its name for the plot: ``--backend``, else a simulated one."""
    if w.ndim != 2:
        raise ValueError(f"weights must be a matrix (out x in), got shape {w.shape}")
    backend = chip_from_flag(args.backend, **remote_kwargs(args))
    if backend is None:
        if w.shape[0] != w.shape[1]:
            raise ValueError(f"weights must be a square matrix for a simulated chip, got shape {w.shape}")
        chip = SimulatedChip(args.topology, int(w.shape[0]), args.preset, seed=args.chip_seed)
        return chip, f"{args.topology} topology, {args.preset} chip"
    if (backend.n_outputs, backend.n_inputs) != w.shape:
        raise ValueError(
            f"weights are {w.shape[0]}x{w.shape[1]} (out x in), but --backend {args.backend} is "
            f"{backend.n_outputs}x{backend.n_inputs}"
        )
    return backend, str(describe_backend(backend).get("backend", args.backend))


def run(args: argparse.Namespace) -> CalibrationResult:
    from sb3_photonic_snn.cli.plots import calibration_curve

    writable_folder(args.out)  # before the work, not after it
    w = _load_matrix(args.weights, "weights")
    chip, name = _chip(args, w)
    inputs = _load_matrix(args.probe_inputs, "probe inputs") if args.probe_inputs else None
    offsets: np.ndarray | Characterization | None = None
    start = _start_voltages(args.init_voltages, chip) if args.init_voltages else None
    if start is not None and args.offsets == "characterize":
        raise ValueError(
            "--init-voltages starts from given voltages: it does not go with --offsets characterize"
        )
    if args.offsets == "characterize":
        if args.init != "model":
            raise ValueError("--offsets characterize needs --init model")
        offsets = _characterize(chip, args.seed)
    elif args.offsets:
        offsets = _load_matrix(args.offsets, "offsets")
    asked = CalibrationSettings(
        iterations=args.iterations,
        delta=args.delta,
        gain=args.gain,
        probe=args.probe,
        init="explicit" if start is not None else args.init,
        objective=args.objective,
        sweeps=args.sweeps,
        newton=args.newton,
        tol=args.tol,
        seed=args.seed,
        reads=args.reads,
    )
    planned = asked.resolve(has_table=offsets is not None)
    total = args.iterations + planned.sweeps + planned.newton
    with _bar(total=total, desc="calibrating", unit="it") as bar:

        def progress(it: int, cos: float, n_meas: int) -> None:
            bar.set_postfix(cos=f"{cos:.4f}", measurements=n_meas)
            bar.update(1)

        kwargs = dataclasses.asdict(asked) | ({} if start is None else {"init": start})
        try:
            result = spgd_calibrate(
                chip, w, probe_inputs=inputs, offsets=offsets, progress=progress, **kwargs
            )
        except KeyboardInterrupt as interrupt:  # Ctrl-C: keep the best setting so far, and say how to go on
            result = getattr(interrupt, "calibration", None)
            if result is None:
                raise
    out = result.save(args.out)
    if isinstance(offsets, Characterization):
        np.save(out / "offsets.npy", offsets.offsets, allow_pickle=False)
    init = "the given voltages" if args.init_voltages else f"init={args.init}"
    calibration_curve(result, out / "similarity.png", f"{name}, {init}")
    return result


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    code, result = run_cli(run, args)
    if result is None:
        return code
    print(
        f"cosine similarity {result.cosine:.4f} after {result.n_measurements} measurements "
        f"({result.wall_time_s:.1f} s); files in {args.out}"
    )
    print(f"stopped: {result.stop}")
    if result.error:
        print(f"warning: the backend failed mid-run ({result.error}); the best result so far was kept")
    if result.warning:
        print(f"warning: {result.warning}")
    if result.stop == "interrupted":
        print(f"interrupted: resume with: {resume_command(args.command_line, args.out)}", file=sys.stderr)
        return INTERRUPTED
    return code


if __name__ == "__main__":
    raise SystemExit(main())
