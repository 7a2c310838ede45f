"""What the command-line entry points share: env-id checks and the one-line error contract (a
message on stderr and exit code 2 for anything the user can fix)."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym

from sb3_photonic_snn.cli.config import ConfigError

USER_ERRORS = (ConfigError, FileNotFoundError, ValueError)
INTERRUPTED = 130  # the exit code of a command stopped by Ctrl-C (the shell's for SIGINT), its work saved
PRETRAINED_SUFFIX = "_pretrained.zip"  # ENV_pretrained.zip: the hybrid model just before the mapping
# the reward evaluations a run reports (before mapping, on the chip, the twin) play episodes seeded
# apart from the training's and the probe states' seeds: seed + EVAL_SEED_OFFSET
EVAL_SEED_OFFSET = 3000


BACKEND_HELP = (
    "the lab's chip instead of a simulated one: a driver by import path, module:factory (factory() builds "
    "it; the module is looked up from the working folder first), or a chip server, grpc://HOST:PORT "
    "(grpcs:// for TLS; the token in SB3_PHOTONIC_CHIP_TOKEN, the CA in SB3_PHOTONIC_CHIP_CA)"
)


def add_remote_flags(parser: argparse.ArgumentParser) -> None:
    """``--timeout``, ``--retries``, ``--lease-wait``: how a ``--backend grpc://`` chip server is called."""
    parser.add_argument("--timeout", type=float, default=None, help="chip server: deadline of a call, s (10)")
    parser.add_argument(
        "--retries", type=int, default=None, help="chip server: tries after the first (the budget's)"
    )
    parser.add_argument(
        "--lease-wait", type=float, default=None, help="chip server: wait for another's lease, s (20)"
    )


def remote_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The chip-server settings given on the command line, as ``RemoteChip`` keyword arguments."""
    given = {"timeout_s": args.timeout, "retries": args.retries, "lease_wait_s": args.lease_wait}
    return {k: v for k, v in given.items() if v is not None}


def add_version(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--version`` on a command: this package's version and the SB3 and torch it runs with."""
    from importlib.metadata import PackageNotFoundError, version

    from sb3_photonic_snn import __version__

    def installed(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    sb3, torch = installed("stable-baselines3"), installed("torch")
    text = f"sb3_photonic_snn {__version__} (stable-baselines3 {sb3}, torch {torch})"
    parser.add_argument("--version", action="version", version=text)
    return parser


def load_hint(err: BaseException, safe: bool) -> str:
    """What to add to a model file's load error: ``--trust-pickle`` only where the safe loader refused a
    whole file it cannot describe, never for a damaged one (which no loader reads)."""
    from sb3_photonic_snn.safe_zip import UnsafeContent

    unsafe = isinstance(err, UnsafeContent) or isinstance(err.__cause__, UnsafeContent)
    return " (a file you trust can be loaded with --trust-pickle)" if safe and unsafe else ""


def load_model(path: str | Path, safe: bool = True, backend: Any = None, device: str = "auto") -> Any:
    """The ``PhotonicSNNTD3`` at ``path``: without unpickling anything unless ``safe=False``
    (``--trust-pickle``); a user error naming the file otherwise."""
    from sb3_photonic_snn.td3 import PhotonicSNNTD3

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"model file not found: {path}")
    try:
        return PhotonicSNNTD3.load(p, safe=safe, backend=backend, device=device)
    except ValueError as err:  # the messages name the file and the entry
        raise ConfigError(f"cannot load model: {err}{load_hint(err, safe)}") from err


def check_env_id(env_id: str) -> None:
    try:
        gym.spec(env_id)
    except gym.error.Error as err:
        raise ConfigError(f"unknown env id {env_id!r}: {err}") from err


def writable_folder(path: str | Path) -> Path:
    """``path`` as a folder that exists and takes files, checked before any work is spent."""
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-check"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise ConfigError(f"cannot write to {folder}: {err.strerror or err}") from err
    return folder


def rerun_command(module: str, command_line: list[str], drop: set[str], tail: list[str]) -> str:
    """``python -m sb3_photonic_snn.MODULE`` with ``command_line`` less the flags in ``drop`` (given as
    ``--flag value`` or ``--flag=value``), then ``tail``: the command that goes on from where a run
    stopped."""
    kept, skip = [], False
    for arg in command_line:
        if skip:
            skip = False
        elif arg in drop:
            skip = True
        elif arg.split("=", 1)[0] not in drop:
            kept.append(arg)
    return shlex.join(["python", "-m", f"sb3_photonic_snn.{module}", *kept, *tail])


class MuJoCoWarning(UserWarning):
    """A warning of MuJoCo's model compiler (which prints it itself at every env made, without this)."""


def _mujoco_warning(message: str) -> None:
    warnings.warn(f"MuJoCo: {message}", MuJoCoWarning, stacklevel=2)


V4_DEPRECATION = "is out of date"  # gymnasium's words for a v4 MuJoCo env
_SHOWN: set[tuple[type, str]] = set()  # the env warnings shown in this process


def _repeated(category: type[Warning], text: str) -> bool:
    """Whether this env warning was shown before in this process (and note it if not)."""
    if not (issubclass(category, MuJoCoWarning) or V4_DEPRECATION in text):
        return False
    seen = (category, text) in _SHOWN
    _SHOWN.add((category, text))
    return seen


def quiet_repeats() -> None:
    """Gymnasium's deprecation of the v4 MuJoCo envs and MuJoCo's own compiler warnings (HalfCheetah's
    ``settotalmass``), each said once per command, not at every env made. Python's ``"once"`` filter alone
    forgets what it showed whenever any filter changes (``subprocess.run`` changes them), so repeats are
    dropped where warnings are shown, by ``warnings.showwarning``, Python's hook for that."""
    warnings.filterwarnings("once", message=f".*{V4_DEPRECATION}", category=DeprecationWarning)
    warnings.filterwarnings("once", category=MuJoCoWarning)
    show = warnings.showwarning
    if not getattr(show, "drops_repeats", False):

        def show_once(message, category, filename, lineno, file=None, line=None):
            if not _repeated(category, str(message)):
                show(message, category, filename, lineno, file, line)

        show_once.drops_repeats = True
        warnings.showwarning = show_once
    try:
        import mujoco
    except ImportError:  # no MuJoCo envs, nothing to quiet
        return
    mujoco.set_mju_user_warning(_mujoco_warning)


def run_cli(run: Callable[[argparse.Namespace], Any], args: argparse.Namespace) -> tuple[int, Any]:
    """``(0, run(args))``, or ``(2, None)`` after printing ``error: ...`` for a user error.  Torch runs on
    one thread (the train command's ``--num-threads`` sets its own): the networks and the chip's matrices
    are small, and more threads only contend with each other and with the other runs on the machine
    (a live Hopper-v4 evaluation beside a training: tens of minutes instead of minutes)."""
    import torch as th

    th.set_num_threads(1)
    quiet_repeats()
    try:
        return 0, run(args)
    except USER_ERRORS as err:
        print(f"error: {err}", file=sys.stderr)
        return 2, None
    except KeyboardInterrupt:  # Ctrl-C where no stage keeps work of its own (setup, a summary): no traceback
        print("interrupted (Ctrl-C)", file=sys.stderr)
        return INTERRUPTED, None


def relative_to(root: str | Path, path: str | Path) -> str:
    """``path`` as a file written under ``root`` records it: relative to ``root`` ("." for ``root``
    itself, ``..`` steps for a path beside it), so that the folder can move or be shared; a path on
    another drive stays absolute."""
    try:
        return os.path.relpath(Path(path).resolve(), Path(root).resolve())
    except ValueError:
        return str(path)


def recorded(data: dict[str, Any], root: str | Path, keys: tuple[str, ...]) -> dict[str, Any]:
    """``data`` with the paths under ``keys`` made :func:`relative_to` ``root`` (the folder of the file
    it is written to); others, and missing keys, as they were."""
    return {k: relative_to(root, v) if k in keys and isinstance(v, str) and v else v for k, v in data.items()}


def run_file(run: Path, name: str) -> Path:
    """A run's ``config.yml``, ``args.yml`` or ``command.txt``: in its ``ENV/`` folder (the zoo's layout)
    or, in runs made before we ran on the zoo, beside the model."""
    found = [p for p in sorted(Path(run).glob(f"*/{name}")) if p.parent.name != "calibration"]
    return found[0] if found else Path(run) / name
