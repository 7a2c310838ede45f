"""Command line: share an agent on the Hugging Face Hub, and fetch one, as rl-zoo users do.

    python -m sb3_photonic_snn.hub push zoo/photonic_snn_td3/HalfCheetah-v4_tiles64/seed_0 --repo-id ORG/NAME
    python -m sb3_photonic_snn.hub pull --repo-id ORG/NAME --out agents/tiles64

``push`` uploads one agent's run folder (its model zip with the chip state inside, ``report/``,
``summary.json``, ``config.yml``, Fig. 4, ``calibration/``) with the agent's model card as the repo's
``README.md``.  ``pull`` downloads a repo and loads its model without unpickling anything (the zip's
JSON description and ``.npy`` entries), so, unlike ``huggingface_sb3.load_from_hub``, it needs no
``TRUST_REMOTE_CODE``.  Both go through ``huggingface_hub``, which ``rl_zoo3`` already installs; a token
comes from ``--token``, ``HF_TOKEN`` or ``huggingface-cli login``.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sb3_photonic_snn.cli.common import add_version, run_cli
from sb3_photonic_snn.cli.config import ConfigError

SHARED = ("*.zip", "summary.json", "config.yml", "command.txt", "fig4.png", "fig4.json", "report/*",
          "calibration/*", "reference_actions.npz")  # fmt: skip


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m sb3_photonic_snn.hub", description=__doc__.split("\n")[0])
    add_version(p)
    sub = p.add_subparsers(dest="command", required=True)
    push = sub.add_parser("push", help="upload an agent's run folder with its model card")
    push.add_argument("folder", type=Path, help="a run folder, e.g. zoo/photonic_snn_td3/NAME/seed_0")
    push.add_argument("--repo-id", required=True, help="ORG/NAME on the Hub")
    push.add_argument("--token", default=None, help="a Hub token (default: HF_TOKEN or the login)")
    pull = sub.add_parser("pull", help="download an agent and check that it loads without pickle")
    pull.add_argument("--repo-id", required=True)
    pull.add_argument("--out", type=Path, required=True, help="folder to download into")
    return p.parse_args(argv)


def staged(folder: Path, into: Path) -> Path:
    """The files of ``folder`` that an agent's repo holds (:data:`SHARED`), copied under ``into``, with
    the model card (``README.md`` of the agent folder above a ``seed_K`` folder, else its own) on top."""
    if not any(folder.glob("*.zip")):
        raise ConfigError(f"{folder} holds no model zip: give a run folder (e.g. zoo/.../NAME/seed_0)")
    for pattern in SHARED:
        for path in folder.glob(pattern):
            if path.is_file():
                (into / path.relative_to(folder)).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, into / path.relative_to(folder))
    card = next((c for c in (folder.parent / "README.md", folder / "README.md") if c.is_file()), None)
    if card is not None:
        shutil.copy2(card, into / "README.md")
    return into


def push(folder: Path, repo_id: str, token: str | None = None, api: Any = None) -> str:
    """Upload ``folder`` (see :func:`staged`) to the model repo ``repo_id``; returns the repo's URL.

    :param folder: an agent's run folder.
    :param repo_id: ``ORG/NAME``.
    :param token: a Hub token (None: the environment's or the login's).
    :param api: a ``huggingface_hub.HfApi`` (None: a new one).
    """
    if api is None:
        from huggingface_hub import HfApi

        api = HfApi(token=token)
    url = api.create_repo(repo_id=repo_id, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        api.upload_folder(folder_path=str(staged(Path(folder), Path(tmp))), repo_id=repo_id,
                          commit_message=f"sb3_photonic_snn agent from {Path(folder).name}")  # fmt: skip
    return str(url)


def pull(repo_id: str, out: Path, download: Callable[..., str] | None = None) -> Path:
    """Download the repo ``repo_id`` into ``out`` and load its model without unpickling; returns the
    model zip.

    :param repo_id: ``ORG/NAME``.
    :param out: the folder to download into.
    :param download: ``huggingface_hub.snapshot_download`` or a stand-in with its ``repo_id`` and
        ``local_dir`` keywords (None: the real one).
    """
    if download is None:
        from huggingface_hub import snapshot_download as download
    folder = Path(download(repo_id=repo_id, local_dir=str(out)))
    zips = sorted(folder.glob("*.zip"))
    if len(zips) != 1:
        raise ConfigError(f"{repo_id}: expected one model zip at the top of the repo, found {len(zips)}")
    from sb3_photonic_snn import PhotonicSNNTD3

    PhotonicSNNTD3.load(zips[0], safe=True)  # reads nothing pickled
    return zips[0]


def run(args: argparse.Namespace) -> Any:
    if args.command == "push":
        url = push(args.folder, args.repo_id, args.token)
        print(f"pushed {args.folder} to {url}")
        return url
    path = pull(args.repo_id, args.out)
    print(f"{path} loads without pickle; evaluate it with:")
    print(f"python -m sb3_photonic_snn.evaluate --model {path} --out report/")
    return path


def main(argv: list[str] | None = None) -> int:
    return run_cli(run, parse_args(argv))[0]
