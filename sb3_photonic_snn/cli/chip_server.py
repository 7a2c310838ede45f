"""Command line: serve a chip over gRPC (``sb3_photonic_snn/remote/chip_service.proto``).

    python -m sb3_photonic_snn.chip_server --backend my_lab:make_chip --token-file TOKEN [--port 50051]
    python -m sb3_photonic_snn.chip_server --simulated paper:16:typical:0 --token-file TOKEN
    python -m sb3_photonic_snn.chip_server --tokens-file USERS --issue alice   # prints alice's token once
    python -m sb3_photonic_snn.chip_server --simulated paper:16:typical:0 --tokens-file USERS

Listens on 127.0.0.1 unless ``--host`` says otherwise.  Every call must carry a token: the one token
(``--token-file``'s first line, or the ``SB3_PHOTONIC_CHIP_TOKEN`` variable), or one of the named users'
of ``--tokens-file`` (JSON of name -> token hash; ``--issue NAME`` and ``--revoke NAME`` edit it, and a
running server reads it again when it changes).  ``--tls-cert`` and ``--tls-key`` (PEM) switch TLS on.
``--state FILE`` keeps the programmed voltages, so that a restarted server programs them again.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
from pathlib import Path
from typing import Any

from sb3_photonic_snn.cli.common import BACKEND_HELP, add_version, run_cli
from sb3_photonic_snn.cli.config import ConfigError
from sb3_photonic_snn.photonics import SimulatedChip
from sb3_photonic_snn.pipeline.chips import chip_from_flag
from sb3_photonic_snn.remote.tokens import TOKEN_ENV, TokenTable, check_private, issue, revoke


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m sb3_photonic_snn.chip_server", description=__doc__.split("\n")[0]
    )
    add_version(p)
    chip = p.add_mutually_exclusive_group()
    chip.add_argument("--backend", metavar="MODULE:FACTORY", help=BACKEND_HELP)
    chip.add_argument(
        "--simulated", metavar="TOPOLOGY:N:PRESET:SEED", help="a simulated chip, e.g. paper:16:typical:0"
    )
    p.add_argument("--host", default="127.0.0.1", help="the address to listen on (default: localhost only)")
    p.add_argument("--port", type=int, default=50051, help="0: any free port (printed)")
    secret = p.add_mutually_exclusive_group()
    secret.add_argument(
        "--token-file", help=f"the one token, first line of this file (else the {TOKEN_ENV} variable)"
    )
    secret.add_argument("--tokens-file", help="named users: JSON of name -> token hash (see --issue)")
    users = p.add_mutually_exclusive_group()
    users.add_argument("--issue", metavar="NAME", help="add a user to --tokens-file, print its token, exit")
    users.add_argument("--revoke", metavar="NAME", help="remove a user from --tokens-file, exit")
    p.add_argument("--tls-cert", help="server certificate chain, PEM (with --tls-key: TLS on)")
    p.add_argument("--tls-key", help="server private key, PEM")
    p.add_argument("--state", help="JSON file that keeps the programmed voltages across restarts")
    p.add_argument(
        "--insecure", action="store_true", help="allow plain text on a network address (the token in clear)"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=8,
        help="threads answering calls (at most workers - 2 wait for the lease)",
    )
    p.add_argument("--log-calls", action="store_true", help="log every call with its user and address")
    p.add_argument(
        "--rate-limit",
        type=float,
        default=None,
        metavar="CALLS_PER_S",
        help="calls per second per user (bursts of one second's worth); over it: RESOURCE_EXHAUSTED",
    )
    p.add_argument("--lease-ttl", type=float, default=30.0, help="seconds a lease lasts after its last call")
    p.add_argument(
        "--max-wait", type=float, default=600.0, help="longest wait for another client's lease (s)"
    )
    return p.parse_args(argv)


def _backend(args: argparse.Namespace) -> Any:
    if args.backend:
        return chip_from_flag(args.backend)
    parts = args.simulated.split(":")
    if len(parts) != 4 or not parts[1].isdigit() or not parts[3].isdigit():
        raise ConfigError(
            f"--simulated must be TOPOLOGY:N:PRESET:SEED, e.g. paper:16:typical:0, got {args.simulated!r}"
        )
    return SimulatedChip(parts[0], int(parts[1]), parts[2], seed=int(parts[3]))


def _tokens(args: argparse.Namespace) -> TokenTable:
    """The users the server answers: the tokens file's, or the one token's."""
    try:
        if args.tokens_file:
            return TokenTable.load(args.tokens_file)
        if args.token_file:
            path = Path(args.token_file)
            if not path.is_file():
                raise ConfigError(f"token file not found: {path}")
            check_private(path)  # as ssh refuses a key others can read
            lines = path.read_text().splitlines()
            token = lines[0].strip() if lines else ""
        else:
            token = os.environ.get(TOKEN_ENV, "")
        return TokenTable.single(token)
    except ValueError as err:
        raise ConfigError(str(err)) from err


def _edit_users(args: argparse.Namespace) -> None:
    """``--issue NAME`` or ``--revoke NAME`` on the tokens file."""
    if not args.tokens_file:
        raise ConfigError("--issue and --revoke edit a --tokens-file")
    try:
        if args.issue:
            token = issue(args.tokens_file, args.issue)
            print(f"token of {args.issue} (shown once; the file keeps only its hash):\n{token}", flush=True)
        else:
            revoke(args.tokens_file, args.revoke)
            print(f"revoked {args.revoke}: its token is refused from the server's next call on", flush=True)
    except ValueError as err:
        raise ConfigError(str(err)) from err


def _tls(args: argparse.Namespace) -> tuple[bytes, bytes] | None:
    if bool(args.tls_cert) != bool(args.tls_key):
        raise ConfigError("TLS needs both --tls-cert and --tls-key")
    if not args.tls_cert:
        return None
    return Path(args.tls_key).read_bytes(), Path(args.tls_cert).read_bytes()


def run(args: argparse.Namespace) -> int:
    import torch as th

    from sb3_photonic_snn.remote import serve

    if args.issue or args.revoke:
        _edit_users(args)
        return 0
    if not (args.backend or args.simulated):
        raise ConfigError("the chip server needs a chip: --backend MODULE:FACTORY or --simulated ...")
    th.set_num_threads(1)  # one core for the chip's simulation, as the train command runs
    logging.basicConfig(
        level=logging.DEBUG if args.log_calls else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    backend, tokens, tls = _backend(args), _tokens(args), _tls(args)
    try:
        server, port = serve(
            backend,
            address=f"{args.host}:{args.port}",
            tokens=tokens,
            tls=tls,
            insecure=args.insecure,
            workers=args.workers,
            lease_ttl_s=args.lease_ttl,
            max_wait_s=args.max_wait,
            state_file=args.state,
            rate_limit=args.rate_limit,
        )
    except (OSError, ValueError) as err:  # the port in use, too few workers
        raise ConfigError(str(err)) from err
    scheme = "grpcs" if tls else "grpc"
    print(f"serving {backend!r} at {scheme}://{args.host}:{port}", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stop.wait()
    except KeyboardInterrupt:
        pass
    server.stop(grace=2).wait()
    return port


def main(argv: list[str] | None = None) -> int:
    return run_cli(run, parse_args(argv))[0]


if __name__ == "__main__":
    raise SystemExit(main())
