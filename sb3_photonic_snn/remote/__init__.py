"""A chip on another machine: the backend protocol over gRPC.

* ``chip_service.proto``: the service, for a lab that writes its own server (any language).
* :func:`serve` (``server.py``): any Python backend behind the service, with a token, a lease and
  server-side bounds; ``python -m sb3_photonic_snn.chip_server`` is its command.
* :class:`RemoteChip` (``client.py``): the client, a ``PhotonicBackend``.
* :class:`TokenTable` (``tokens.py``): the users a server answers, named tokens checked by their hashes.

Needs ``grpcio`` and ``protobuf`` (``pip install -e '.[lab]'``).  No RL imports.
"""

from sb3_photonic_snn.remote.client import RemoteChip
from sb3_photonic_snn.remote.server import ChipServicer, serve
from sb3_photonic_snn.remote.tokens import TOKEN_ENV, TokenTable

__all__ = ["TOKEN_ENV", "ChipServicer", "RemoteChip", "TokenTable", "serve"]
