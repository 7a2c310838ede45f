"""The chip service: any :class:`~sb3_photonic_snn.photonics.PhotonicBackend` behind gRPC
(``chip_service.proto``), with a token on every call, an exclusive lease for the client that programs
and measures, server-side bounds, and programmed voltages that survive a restart.  No RL imports.

The lease: ``SetVoltages`` and ``Measure`` take the caller's lease (or renew it, ``lease_ttl_s``); while
another client holds it they wait up to the caller's ``x-lease-wait-s`` (at most ``max_wait_s``) and
then fail with FAILED_PRECONDITION naming the holder.  A crashed holder's lease expires after its TTL.
When the lease passes to a client that programmed the chip before, its own last voltages are programmed
again first, so that no client ever measures another's setting.
"""

from __future__ import annotations

import collections
import ipaddress
import json
import logging
import os
import threading
import time
from collections.abc import Callable
from concurrent import futures
from pathlib import Path
from typing import Any

import grpc
import numpy as np

from sb3_photonic_snn.photonics.backend import PhotonicBackend, describe_backend
from sb3_photonic_snn.remote import chip_service_pb2 as pb
from sb3_photonic_snn.remote.calls import TokenCheck, caller, lease_wait_s
from sb3_photonic_snn.remote.rate import RateLimit
from sb3_photonic_snn.remote.tokens import TOKEN_BITS, TOKEN_ENV, TokenTable, check_token, token_bits  # noqa: F401 (re-exported)

LOG = logging.getLogger("sb3_photonic_snn.chip_server")
SERVICE = "sb3_photonic_snn.chip.ChipService"
MAX_ROWS = 65_536  # the largest Measure batch
MAX_INPUT = 1e6  # the largest |input| a Measure batch may hold
MAX_CLIENTS = 256  # the clients whose last voltages the server keeps (the least recent dropped)
WAIT_SLICE_S = 0.25  # a waiter looks at its caller and at the server's shutdown this often


class Closing(Exception):
    """The server is stopping: a waiting call ends with UNAVAILABLE."""


def shown(holder: str) -> str:
    """What others see of a lease's holder: its user's name, not its process name (which would let a
    holder of the same shared token claim the lease)."""
    return holder.split("/", 1)[0]


def _loopback(host: str) -> bool:
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Busy(Exception):
    """As many calls wait for the lease as the server allows: the next one is refused at once."""


class _Lease:
    """Who may program and measure the chip now, until when; the callers waiting for it, first come
    first served.

    :param ttl_s: how long a lease lasts after its holder's last call.
    :param max_waiters: the most calls that may wait at once (each holds a worker thread); the next one
        is refused (:class:`Busy`), so that the holder's own calls always find a thread.
    """

    def __init__(self, ttl_s: float, max_waiters: int = 6) -> None:
        self.ttl_s, self.holder, self.until = ttl_s, "", 0.0
        self.max_waiters = max_waiters
        self.cond = threading.Condition()
        self.queue: collections.deque[object] = collections.deque()  # one ticket per waiting call
        self.closing = False  # set by close(): every waiter ends

    def free_for(self, client: str) -> bool:
        return not self.holder or self.holder == client or time.monotonic() >= self.until

    def take(self, client: str, wait_s: float, active: Callable[[], bool] = lambda: True) -> bool | None:
        """Take or renew the lease for ``client``, waiting (in arrival order) up to ``wait_s`` while the
        caller is ``active``; True when it changed hands, None when the caller went away (nothing
        taken).  :class:`Closing` when the server stops meanwhile, :class:`Busy` when too many wait."""
        with self.cond:
            if self.closing:
                raise Closing("the chip server is stopping")
            renewal = self.holder == client and time.monotonic() < self.until
            if renewal or (not self.queue and self.free_for(client)):
                return self._give(client)  # the holder renews; a free chip with no queue is taken
            if len(self.queue) >= self.max_waiters:
                raise Busy(f"{len(self.queue)} calls already wait for the lease; try again later")
            ticket = object()
            self.queue.append(ticket)
            try:
                self._wait_turn(ticket, client, time.monotonic() + wait_s, active)
                return self._give(client)
            except _Gone:
                return None
            finally:
                self.queue.remove(ticket)
                self.cond.notify_all()

    def _wait_turn(self, ticket: object, client: str, deadline: float, active: Callable[[], bool]) -> None:
        """Until ``ticket`` heads the queue and the lease is free for ``client`` (woken by a release, a
        departure, or when the lease runs out)."""
        while not (self.queue[0] is ticket and self.free_for(client)):
            if self.closing:
                raise Closing("the chip server is stopping")
            if not active():  # a cancelled or timed-out caller leaves no ghost lease behind
                raise _Gone
            now = time.monotonic()
            if now >= deadline:
                ahead = self.queue.index(ticket)
                left = max(self.until - now, 0.0)
                raise PermissionError(
                    f"the chip is leased by {shown(self.holder)!r} for {left:.1f} s more"
                    + (f", and {ahead} call(s) wait ahead of this one" if ahead else "")
                )
            self.cond.wait(timeout=min(deadline - now, max(self.until - now, 0.0) + 1e-3, WAIT_SLICE_S))
        if self.closing:
            raise Closing("the chip server is stopping")

    def _give(self, client: str) -> bool:
        changed = self.holder != client
        self.holder, self.until = client, time.monotonic() + self.ttl_s
        return changed

    def release(self, client: str) -> None:
        with self.cond:
            if self.holder == client:
                self.holder, self.until = "", 0.0
                self.cond.notify_all()

    def close(self) -> None:
        with self.cond:
            self.closing = True
            self.cond.notify_all()


class _Gone(Exception):
    """The waiting caller went away."""


class ChipServicer:
    """The service's handlers over one backend; one lock serializes every call that touches the chip.

    :param backend: the chip.
    :param lease_ttl_s: how long a lease lasts after the holder's last call.
    :param max_wait_s: the longest a call waits for another client's lease.
    :param state_file: where the programmed voltages are kept (JSON), so that a restarted server programs
        them again, as a real chip keeps its setting; None: not kept.
    :param tokens: the users, who each caller is (:func:`serve` passes its own).
    :param max_waiters: the most calls that wait for the lease at once (:func:`serve`: its workers less
        two, so that the holder's calls and a quick read always find a thread).
    :param rate_limit: calls per second per user (:class:`RateLimit`; a call over it is refused with
        RESOURCE_EXHAUSTED, which clients retry with backoff); None: no limit.
    """

    def __init__(
        self,
        backend: PhotonicBackend,
        lease_ttl_s: float = 30.0,
        max_wait_s: float = 600.0,
        state_file: str | Path | None = None,
        tokens: TokenTable | None = None,
        max_waiters: int = 6,
        rate_limit: float | None = None,
    ) -> None:
        self.backend, self.max_wait_s = backend, float(max_wait_s)
        self.rate = None if rate_limit is None else RateLimit(rate_limit)
        self.tokens = tokens if tokens is not None else TokenTable({})
        self.lease = _Lease(float(lease_ttl_s), max_waiters)
        self.lock = threading.Lock()
        self.lo, self.hi = (np.asarray(b, dtype=np.float64) for b in backend.voltage_bounds)
        self.last: dict[str, np.ndarray] = {}  # each client's last voltages, the most recent last
        self.state_file = None if state_file is None else Path(state_file)
        if self.state_file is not None and self.state_file.is_file():
            state = json.loads(self.state_file.read_text())
            kept = np.asarray(state["voltages"], dtype=np.float64)
            backend.set_voltages(kept)
            self.last = {c: np.asarray(v, dtype=np.float64) for c, v in state.get("clients", {}).items()}
            LOG.info("programmed the %d voltages kept in %s (%d clients' settings)", kept.size,
                     self.state_file, len(self.last))  # fmt: skip

    # --- handlers --------------------------------------------------------------------------------------

    def get_sizes(self, _req: Any, _ctx: grpc.ServicerContext) -> pb.Sizes:
        b = self.backend
        return pb.Sizes(n_inputs=b.n_inputs, n_outputs=b.n_outputs, n_controls=b.n_controls)

    def get_bounds(self, _req: Any, _ctx: grpc.ServicerContext) -> pb.Bounds:
        return pb.Bounds(low=self.lo.tolist(), high=self.hi.tolist())

    def set_voltages(self, req: pb.Voltages, ctx: grpc.ServicerContext) -> pb.Empty:
        v = np.asarray(req.values, dtype=np.float64)
        if (
            v.shape != self.lo.shape
            or not np.all(np.isfinite(v))
            or np.any(v < self.lo)
            or np.any(v > self.hi)
        ):
            ctx.abort(
                grpc.StatusCode.INVALID_ARGUMENT, f"{v.size} voltages, not {self.lo.size} within the bounds"
            )
        client = self._take_lease(ctx)
        with self.lock:
            self.backend.set_voltages(v)
            self._remember(client, v)
            self._keep(v)
        return pb.Empty()

    def get_voltages(self, _req: Any, _ctx: grpc.ServicerContext) -> pb.Voltages:
        with self.lock:
            return pb.Voltages(values=np.asarray(self.backend.get_voltages(), dtype=np.float64).tolist())

    def measure(self, req: pb.Batch, ctx: grpc.ServicerContext) -> pb.Batch:
        n = self.backend.n_inputs
        if req.cols != n or not 1 <= req.rows <= MAX_ROWS or len(req.data) != 8 * req.rows * req.cols:
            ctx.abort(
                grpc.StatusCode.INVALID_ARGUMENT,
                f"Batch: inputs must be (rows, {n}) float64 with 1 <= rows <= {MAX_ROWS}, "
                f"got rows={req.rows}, cols={req.cols} and {len(req.data)} bytes",
            )
        x = np.frombuffer(req.data, dtype="<f8").reshape(req.rows, req.cols).copy()  # writable, for torch
        if not np.all(np.isfinite(x)) or np.abs(x).max() > MAX_INPUT:
            ctx.abort(
                grpc.StatusCode.INVALID_ARGUMENT,
                f"Batch.data: every input must be finite with |x| <= {MAX_INPUT:g}",
            )
        self._take_lease(ctx)
        with self.lock:
            y = np.asarray(self.backend.measure(x), dtype="<f8")
        return pb.Batch(rows=y.shape[0], cols=y.shape[1], data=np.ascontiguousarray(y).tobytes())

    def describe(self, _req: Any, _ctx: grpc.ServicerContext) -> pb.Description:
        return pb.Description(json=json.dumps(describe_backend(self.backend)))

    def heater_power(self, _req: Any, _ctx: grpc.ServicerContext) -> pb.Power:
        read = getattr(self.backend, "heater_power_w", None)
        if not callable(read):
            return pb.Power(available=False)
        with self.lock:
            return pb.Power(available=True, watts=float(read()))

    def get_lease(self, _req: Any, _ctx: grpc.ServicerContext) -> pb.Lease:
        lease = self.lease
        with lease.cond:
            active = lease.holder and time.monotonic() < lease.until
            left = lease.until - time.monotonic() if active else 0.0
            # the holder's user name only: its process name would be of no use to anyone else
            return pb.Lease(holder=shown(lease.holder) if active else "", expires_in_s=left)

    def release(self, _req: Any, ctx: grpc.ServicerContext) -> pb.Empty:
        _, client = caller(ctx, self.tokens)
        if self.lease.holder == client:
            LOG.info("lease released by %s (%s)", client, ctx.peer())
        self.lease.release(client)  # only the holder's own release frees it
        return pb.Empty()

    # --- helpers ---------------------------------------------------------------------------------------

    def _take_lease(self, ctx: grpc.ServicerContext) -> str:
        _, client = caller(ctx, self.tokens)
        wait = min(lease_wait_s(ctx), self.max_wait_s)
        try:
            changed = self.lease.take(client, wait, ctx.is_active)
        except PermissionError as err:
            ctx.abort(grpc.StatusCode.FAILED_PRECONDITION, str(err))
        except Closing as err:
            ctx.abort(grpc.StatusCode.UNAVAILABLE, str(err))
        except Busy as err:
            ctx.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, str(err))
        if changed is None:  # the caller went away while it waited
            ctx.abort(grpc.StatusCode.CANCELLED, "the call ended while it waited for the lease")
        if changed:
            LOG.info("lease taken by %s (%s)", client, ctx.peer())
        if changed and client in self.last:  # its own setting back before it measures
            with self.lock:
                self.backend.set_voltages(self.last[client])
                self._keep(self.last[client])
        return client

    def _remember(self, client: str, v: np.ndarray) -> None:
        """``client``'s last voltages, the :data:`MAX_CLIENTS` most recent clients kept."""
        self.last.pop(client, None)
        self.last[client] = v.copy()
        while len(self.last) > MAX_CLIENTS:
            self.last.pop(next(iter(self.last)))

    def _keep(self, v: np.ndarray) -> None:
        """The chip's voltages and every kept client's, in the state file, written whole (a temporary
        file, then a rename), so that a restarted server gives each client its own setting back."""
        if self.state_file is None:
            return
        partial = self.state_file.with_name(self.state_file.name + ".partial")
        clients = {c: u.tolist() for c, u in self.last.items()}
        partial.write_text(json.dumps({"voltages": v.tolist(), "clients": clients}))
        os.replace(partial, self.state_file)

    def handlers(self) -> grpc.GenericRpcHandler:
        unary = grpc.unary_unary_rpc_method_handler
        table: dict[str, tuple[Callable, Any]] = {
            "GetSizes": (self.get_sizes, pb.Empty),
            "GetBounds": (self.get_bounds, pb.Empty),
            "SetVoltages": (self.set_voltages, pb.Voltages),
            "GetVoltages": (self.get_voltages, pb.Empty),
            "Measure": (self.measure, pb.Batch),
            "Describe": (self.describe, pb.Empty),
            "HeaterPower": (self.heater_power, pb.Empty),
            "GetLease": (self.get_lease, pb.Empty),
            "Release": (self.release, pb.Empty),
        }
        methods = {
            name: unary(
                self._logged(name, fn),
                request_deserializer=req.FromString,
                response_serializer=lambda m: m.SerializeToString(),
            )
            for name, (fn, req) in table.items()
        }
        return grpc.method_handlers_generic_handler(SERVICE, methods)

    def _logged(self, method: str, fn: Callable) -> Callable:
        """``fn``, each call logged (DEBUG) with the caller's user, client and address, and refused with
        RESOURCE_EXHAUSTED when its user is over the rate limit."""

        def call(req: Any, ctx: grpc.ServicerContext) -> Any:
            debug = LOG.isEnabledFor(logging.DEBUG)
            who = caller(ctx, self.tokens) if debug or self.rate is not None else None  # one token lookup
            if debug:
                LOG.debug("%s by %s (%s)", method, who[1], ctx.peer())
            if self.rate is not None and not self.rate.allow(who[0]):
                LOG.warning("%s by %s (%s) over the rate limit", method, who[0], ctx.peer())
                ctx.abort(
                    grpc.StatusCode.RESOURCE_EXHAUSTED,
                    f"over the rate limit of {self.rate.rate:g} calls per second per user: retry later",
                )
            return fn(req, ctx)

        return call


class ChipServer:
    """A running chip server: the gRPC server and its servicer.  :meth:`stop` first ends every call
    waiting for the lease (UNAVAILABLE), then stops gRPC.

    :param server: the started gRPC server.
    :param servicer: its :class:`ChipServicer`.
    """

    def __init__(self, server: grpc.Server, servicer: ChipServicer) -> None:
        self.server, self.servicer = server, servicer

    def stop(self, grace: float | None = None) -> threading.Event:
        self.servicer.lease.close()
        return self.server.stop(grace)

    def wait_for_termination(self, timeout: float | None = None) -> bool:
        return self.server.wait_for_termination(timeout)


def serve(
    backend: PhotonicBackend,
    token: str | None = None,
    address: str = "127.0.0.1:50051",
    tls: tuple[bytes, bytes] | None = None,
    workers: int = 8,
    insecure: bool = False,
    tokens: TokenTable | None = None,
    **servicer_kwargs: Any,
) -> tuple[ChipServer, int]:
    """Start serving ``backend``; returns the server and its port (``address`` may end in ``:0``).

    :param backend: the chip.
    :param token: one secret every call must carry (:data:`TOKEN_BITS` bits of entropy at least): one
        user, :data:`~sb3_photonic_snn.remote.tokens.SHARED`.
    :param tokens: instead, named users (:class:`~sb3_photonic_snn.remote.tokens.TokenTable`, a
        tokens file): each caller is known by its token's name, and only the holder renews or releases
        its lease.
    :param address: ``host:port``; localhost by default (``0.0.0.0:PORT`` to listen on the network).
    :param tls: ``(private key PEM, certificate chain PEM)`` for TLS; None: plain text, on a loopback
        address only unless ``insecure``.
    :param workers: threads answering calls; calls waiting for the lease hold one each, at most
        ``workers - 2`` of them (the next is refused with RESOURCE_EXHAUSTED, which clients retry).
    :param insecure: allow plain text on a network address (the token then travels in clear).
    :param servicer_kwargs: :class:`ChipServicer`'s lease and state settings.
    """
    if (token is None) == (tokens is None):
        raise ValueError("serve needs a token or a tokens table, not both")
    tokens = tokens if tokens is not None else TokenTable.single(token)
    host = address.rsplit(":", 1)[0]
    if tls is None and not insecure and not _loopback(host):
        raise ValueError(
            f"plain text on {host} would send the token in clear over the network: give TLS "
            "(--tls-cert and --tls-key) or, on a network you trust, --insecure"
        )
    if workers < 3:
        raise ValueError(
            f"the chip server needs 3 workers at least (the holder's, a reader's, a waiter's), got {workers}"
        )
    servicer = ChipServicer(backend, tokens=tokens, max_waiters=workers - 2, **servicer_kwargs)
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=workers),
        interceptors=[TokenCheck(tokens)],
        options=[("grpc.so_reuseport", 0)],  # a port in use is an error, not shared with another server
    )
    server.add_generic_rpc_handlers((servicer.handlers(),))
    try:
        if tls is None:
            port = server.add_insecure_port(address)
        else:
            port = server.add_secure_port(address, grpc.ssl_server_credentials([tls]))
    except RuntimeError as err:  # grpc's word for a port it cannot bind
        raise OSError(f"cannot listen on {address}: the port is in use or not ours ({err})") from err
    if port == 0:
        raise OSError(f"cannot listen on {address}: the port is in use or not ours")
    server.start()
    return ChipServer(server, servicer), port
