"""``RemoteChip``: a :class:`~sb3_photonic_snn.photonics.PhotonicBackend` that is a chip server
(:mod:`sb3_photonic_snn.remote.server`) somewhere else.  No RL imports."""

from __future__ import annotations

import json
import os
import time
import uuid
from typing import Any

import grpc
import numpy as np
import torch as th

from sb3_photonic_snn.photonics.backend_checker import BackendError
from sb3_photonic_snn.photonics.chip import PhaseLaw
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.remote import chip_service_pb2 as pb
from sb3_photonic_snn.remote.server import SERVICE, TOKEN_ENV

RETRIED = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED, grpc.StatusCode.RESOURCE_EXHAUSTED)


def _topology(served: dict[str, Any], n_controls: int) -> Topology | None:
    """The mesh a served description names (``topology``, ``n``), if it fits the controls."""
    try:
        topo = Topology.build(str(served["topology"]), int(served["n"]))
    except (KeyError, ValueError, TypeError):
        return None
    return topo if topo.n_controls == n_controls else None


def _phase_law(served: dict[str, Any]) -> PhaseLaw | None:
    where = served.get("config", served)
    try:
        return PhaseLaw(str(where["phase_law"]), float(where["v_pi"]))
    except (KeyError, ValueError, TypeError):
        return None


class RemoteChip:
    """The chip behind a chip server, through the backend protocol; goes wherever a ``SimulatedChip``
    goes (calibration, ``map_to_chip``, live mode, ``load(..., backend=)``, ``--backend grpc://...``).

    Every call has a deadline; a call that finds the server unreachable or slow is tried again, 0.5 s,
    1 s, 2 s, then every 4 s apart, for ``retry_budget_s`` (long enough for a server restart: the channel
    reconnects) and at most ``retries`` times, then raises
    :class:`~sb3_photonic_snn.photonics.BackendError`.  Calls that program or measure hold the server's
    lease for this client; while another client holds it they wait up to ``lease_wait_s`` (by default
    less than the server's default lease of 30 s, so that a waiter gives up before a lease it waited
    behind could expire and be taken).

    :param address: ``host:port`` of the server.
    :param token: the server's token (default: the ``SB3_PHOTONIC_CHIP_TOKEN`` variable).
    :param root_certificates: PEM of the CA that signed the server's certificate, for TLS (None: plain).
    :param timeout_s: the deadline of each call.
    :param retries: tries after the first at most, for a server that is down or slow (None: as many as
        the budget allows).
    :param lease_wait_s: how long a call waits for another client's lease.
    :param retry_budget_s: how long a call keeps trying a server that is down or slow.
    :param client_id: this client's name in the server's lease (default: a random one).
    :param topology: the chip's mesh design, for the model start (default: from the served description,
        when it names ``topology`` and ``n``, as a ``SimulatedChip``'s does).
    :param phase_law: the chip's voltage-to-phase law (default: from the description's ``phase_law`` and
        ``v_pi``, at its top level or in its ``config``).
    """

    def __init__(
        self,
        address: str,
        token: str | None = None,
        root_certificates: bytes | None = None,
        timeout_s: float = 10.0,
        retries: int | None = None,
        lease_wait_s: float = 20.0,
        client_id: str | None = None,
        topology: Topology | None = None,
        phase_law: PhaseLaw | None = None,
        retry_budget_s: float = 30.0,
    ) -> None:
        token = token if token is not None else os.environ.get(TOKEN_ENV, "")
        if not token:
            raise BackendError(f"RemoteChip({address!r}) needs the server's token (token=, or {TOKEN_ENV})")
        self.address, self.timeout_s = address, float(timeout_s)
        self.retries = None if retries is None else int(retries)
        self.retry_budget_s = float(retry_budget_s)
        self.client_id = client_id or f"client-{uuid.uuid4().hex[:8]}"
        self._metadata = (
            ("authorization", f"Bearer {token}"),
            ("x-client-id", self.client_id),
            ("x-lease-wait-s", str(float(lease_wait_s))),
        )
        self.lease_wait_s = float(lease_wait_s)
        self._calls: dict[str, Any] = {}
        if root_certificates is None:
            self._channel = grpc.insecure_channel(address)
        else:
            self._channel = grpc.secure_channel(address, grpc.ssl_channel_credentials(root_certificates))
        sizes = self._call("GetSizes", pb.Empty(), pb.Sizes)
        self._sizes = (sizes.n_inputs, sizes.n_outputs, sizes.n_controls)
        bounds = self._call("GetBounds", pb.Empty(), pb.Bounds)
        self._bounds = (np.asarray(bounds.low, dtype=np.float64), np.asarray(bounds.high, dtype=np.float64))
        served = self.describe()["served"]
        self.topology = topology if topology is not None else _topology(served, self.n_controls)
        self.phase_law = phase_law if phase_law is not None else _phase_law(served)

    # --- the protocol ---------------------------------------------------------------------------------

    @property
    def n_inputs(self) -> int:
        return self._sizes[0]

    @property
    def n_outputs(self) -> int:
        return self._sizes[1]

    @property
    def n_controls(self) -> int:
        return self._sizes[2]

    @property
    def voltage_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._bounds[0].copy(), self._bounds[1].copy()

    def set_voltages(self, v: np.ndarray) -> None:
        v = np.asarray(v, dtype=np.float64)
        lo, hi = self._bounds
        if v.shape != lo.shape or np.any(v < lo) or np.any(v > hi):
            raise ValueError(f"voltages outside the bounds (or not {lo.size} of them)")  # never clamp
        self._call("SetVoltages", pb.Voltages(values=v.tolist()), pb.Empty, wait=True)

    def get_voltages(self) -> np.ndarray:
        return np.asarray(self._call("GetVoltages", pb.Empty(), pb.Voltages).values, dtype=np.float64)

    def measure(self, x: np.ndarray | th.Tensor) -> np.ndarray:
        x = np.asarray(x.detach().cpu().numpy() if isinstance(x, th.Tensor) else x, dtype=np.float64)
        x = x.reshape(-1, self.n_inputs)
        batch = pb.Batch(
            rows=x.shape[0], cols=x.shape[1], data=np.ascontiguousarray(x, dtype="<f8").tobytes()
        )
        y = self._call("Measure", batch, pb.Batch, wait=True)
        return np.frombuffer(y.data, dtype="<f8").reshape(y.rows, y.cols).astype(np.float64)

    def describe(self) -> dict[str, Any]:
        served = json.loads(self._call("Describe", pb.Empty(), pb.Description).json)
        return {
            "backend": "RemoteChip",
            "address": self.address,
            "n_inputs": self.n_inputs,
            "n_outputs": self.n_outputs,
            "n_controls": self.n_controls,
            "serial": served.get("serial"),
            "served": served,
        }

    def heater_power_w(self) -> float:
        power = self._call("HeaterPower", pb.Empty(), pb.Power)
        if not power.available:
            raise AttributeError("the served backend reports no heater power")
        return float(power.watts)

    # --- the lease ------------------------------------------------------------------------------------

    def lease(self) -> tuple[str, float]:
        """The server's lease now: its holder ('' when free) and the seconds it has left."""
        lease = self._call("GetLease", pb.Empty(), pb.Lease)
        return lease.holder, float(lease.expires_in_s)

    def release(self) -> None:
        """Give the lease back (the chip keeps its voltages)."""
        self._call("Release", pb.Empty(), pb.Empty)

    def close(self) -> None:
        try:
            self.release()
        except BackendError:
            pass
        self._channel.close()

    # --- calls ----------------------------------------------------------------------------------------

    def _call(self, method: str, request: Any, reply: Any, wait: bool = False) -> Any:
        call = self._calls.get(method)
        if call is None:
            call = self._calls[method] = self._channel.unary_unary(
                f"/{SERVICE}/{method}",
                request_serializer=lambda m: m.SerializeToString(),
                response_deserializer=reply.FromString,
            )
        deadline = self.timeout_s + (self.lease_wait_s if wait else 0.0)
        pause, attempt, give_up = 0.5, 0, time.monotonic() + self.retry_budget_s
        while True:
            try:
                return call(request, timeout=deadline, metadata=self._metadata)
            except grpc.RpcError as err:
                code = err.code()
                if code == grpc.StatusCode.INVALID_ARGUMENT:
                    raise ValueError(f"chip server at {self.address}: {err.details()}") from err
                spent = code not in RETRIED or attempt == self.retries or time.monotonic() + pause > give_up
                if spent:
                    raise BackendError(
                        f"chip server at {self.address}, {method}: {code.name}: {err.details()} "
                        f"(after {attempt + 1} tries)"
                    ) from err
            time.sleep(pause)
            pause, attempt = min(pause * 2, 4.0), attempt + 1

    def __repr__(self) -> str:
        return f"RemoteChip({self.address!r}, {self.n_outputs}x{self.n_inputs}, {self.n_controls} controls)"
