"""The chip server soaked and attacked on loopback: memory under many clients, waiters against a holder,
and every bad field of a call.

    python benchmarks/chip_server_soak.py [--clients 10000] [--calls 100000] [--waiters 100]

1. **Soak**: ``--calls`` calls (each client sets voltages, measures and releases the lease) from
   ``--clients`` distinct client ids, the process's resident memory read every tenth of the way: the
   server keeps the last voltages of its 256 most recent clients only, so memory must stay flat.
2. **Waiters**: a holder (user alice) measures every 0.1 s for 10 s while ``--waiters`` callers of
   another user (bob) each try to wait 5 s for the lease: how many were refused at once
   (RESOURCE_EXHAUSTED), how many waited and timed out, whether every one of the holder's calls was
   answered and whether the lease ever changed hands.
3. **Bad fields**: each malformed call, and the status it got (INVALID_ARGUMENT or UNAUTHENTICATED, with
   no internals in the message).

Writes ``benchmarks/out/chip_server_soak.json``.
"""

from __future__ import annotations

import argparse
import secrets
import sys
import threading
import time
from pathlib import Path

import grpc
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn.photonics import SimulatedChip
from sb3_photonic_snn.remote import RemoteChip, serve
from sb3_photonic_snn.remote import chip_service_pb2 as pb
from sb3_photonic_snn.remote.server import SERVICE
from sb3_photonic_snn.remote.tokens import TokenTable, digest

N = 4  # a small ideal chip: the server's own work, not the chip's, is what is measured


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Caller:
    """Raw calls on one channel, with a client id and a lease wait of the caller's choosing."""

    def __init__(self, address: str, token: str) -> None:
        self.channel, self.token = grpc.insecure_channel(address), token

    def call(self, method: str, request, response, client: str = "c", wait_s: float = 0.0, token=None):
        fn = self.channel.unary_unary(
            f"/{SERVICE}/{method}",
            request_serializer=lambda m: m.SerializeToString(),
            response_deserializer=response.FromString,
        )
        metadata = (("authorization", f"Bearer {token or self.token}"), ("x-client-id", client),
                    ("x-lease-wait-s", str(wait_s)))  # fmt: skip
        return fn(request, metadata=metadata, timeout=30)


def batch(x: np.ndarray) -> pb.Batch:
    x = np.atleast_2d(np.asarray(x, dtype="<f8"))
    return pb.Batch(rows=x.shape[0], cols=x.shape[1], data=x.tobytes())


def soak(address: str, token: str, clients: int, calls: int, low: np.ndarray) -> dict:
    caller, memory, t0 = Caller(address, token), [], time.perf_counter()
    for i in range(calls):
        client, step = f"client-{(i // 3) % clients}", i % 3  # each client programs, measures, releases
        if step == 0:
            caller.call("SetVoltages", pb.Voltages(values=(low + (i % 7) * 0.1).tolist()), pb.Empty, client)
        elif step == 1:
            caller.call("Measure", batch(np.eye(N)[:1]), pb.Batch, client)
        else:
            caller.call("Release", pb.Empty(), pb.Empty, client)
        if (i + 1) % (calls // 10) == 0:
            memory.append(round(rss_mb(), 1))
            print(f"  {i + 1} calls, {memory[-1]} MB", flush=True)
    wall = time.perf_counter() - t0
    return {"calls": calls, "clients": clients, "wall_s": wall, "calls_per_s": calls / wall,
            "rss_mb_every_tenth": memory, "rss_growth_mb_second_half": memory[-1] - memory[4]}  # fmt: skip


def waiters(address: str, tokens: dict[str, str], n: int, low: np.ndarray) -> dict:
    """alice holds the lease; bob's ``n`` callers try to wait for it."""
    token = tokens["bob"]
    holder = RemoteChip(address, token=tokens["alice"], client_id="holder")
    holder.set_voltages(low)
    watcher, outcomes, lock = Caller(address, token), [], threading.Lock()

    def wait(k: int) -> None:
        start = time.monotonic()
        try:
            Caller(address, token).call("Measure", batch(np.eye(N)[:1]), pb.Batch, f"waiter-{k}", 5.0)
            code = "OK"
        except grpc.RpcError as err:
            code = err.code().name
        with lock:
            outcomes.append((code, time.monotonic() - start))

    threads = [threading.Thread(target=wait, args=(k,)) for k in range(n)]
    for t in threads:
        t.start()
    answered, holders, latencies = 0, set(), []
    for _ in range(100):
        t0 = time.perf_counter()
        holder.measure(np.eye(N))
        latencies.append(time.perf_counter() - t0)
        answered += 1
        holders.add(watcher.call("GetLease", pb.Empty(), pb.Lease).holder)
        time.sleep(0.1)
    for t in threads:
        t.join(30)
    holder.release()
    codes = [c for c, _ in outcomes]
    refused = [s for c, s in outcomes if c == "RESOURCE_EXHAUSTED"]
    return {"waiters": n, "holder_calls_answered": answered, "of": 100,
            "holder_p95_latency_ms": 1e3 * float(np.percentile(latencies, 95)),
            "lease_holders_seen": sorted(holders),
            "refused_at_once": len(refused), "slowest_refusal_s": max(refused, default=0.0),
            "waited_then_failed_precondition": codes.count("FAILED_PRECONDITION"),
            "other": sorted(set(codes) - {"RESOURCE_EXHAUSTED", "FAILED_PRECONDITION"})}  # fmt: skip


def bad_fields(address: str, token: str) -> list[dict]:
    caller = Caller(address, token)
    cases = [
        ("Measure: NaN input", "Measure", batch(np.full((1, N), np.nan)), pb.Batch, {}),
        ("Measure: |x| = 1e300", "Measure", batch(np.full((1, N), 1e300)), pb.Batch, {}),
        ("Measure: 0 rows", "Measure", pb.Batch(rows=0, cols=N, data=b""), pb.Batch, {}),
        ("Measure: wrong width", "Measure", batch(np.ones((1, N + 1))), pb.Batch, {}),
        (
            "Measure: bytes short of rows x cols",
            "Measure",
            pb.Batch(rows=2, cols=N, data=b"\0" * 8),
            pb.Batch,
            {},
        ),
        ("Measure: 65,537 rows", "Measure", pb.Batch(rows=65537, cols=N, data=b""), pb.Batch, {}),
        ("SetVoltages: too few", "SetVoltages", pb.Voltages(values=[0.0]), pb.Empty, {}),
        ("SetVoltages: NaN", "SetVoltages", pb.Voltages(values=[float("nan")] * 16), pb.Empty, {}),
        ("SetVoltages: out of bounds", "SetVoltages", pb.Voltages(values=[1e9] * 16), pb.Empty, {}),
        ("x-lease-wait-s: nan", "Measure", batch(np.eye(N)[:1]), pb.Batch, {"wait_s": "nan"}),
        ("x-lease-wait-s: -1", "Measure", batch(np.eye(N)[:1]), pb.Batch, {"wait_s": "-1"}),
        ("token: one character short", "GetSizes", pb.Empty(), pb.Sizes, {"token": token[:-1]}),
        ("token: none", "GetSizes", pb.Empty(), pb.Sizes, {"token": " "}),
    ]
    rows = []
    for name, method, request, response, kw in cases:
        try:
            caller.call(method, request, response, **kw)
            rows.append({"case": name, "status": "OK", "message": ""})
        except grpc.RpcError as err:
            details = err.details() or ""
            rows.append({"case": name, "status": err.code().name, "message": details[:120],
                         "internals": "Traceback" in details or "File \"" in details})  # fmt: skip
        print(f"  {name}: {rows[-1]['status']}", flush=True)
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--clients", type=int, default=10_000)
    p.add_argument("--calls", type=int, default=100_000)
    p.add_argument("--waiters", type=int, default=100)
    args = p.parse_args()
    token = secrets.token_urlsafe(32)
    chip = SimulatedChip("paper", N, "ideal", seed=0)
    server, port = serve(chip, token, "127.0.0.1:0", lease_ttl_s=0.5)
    address, low = f"127.0.0.1:{port}", np.asarray(chip.voltage_bounds[0], dtype=np.float64)
    print("soak:", flush=True)
    result = {"soak": soak(address, token, args.clients, args.calls, low)}
    server.stop(0)
    users = {name: secrets.token_urlsafe(32) for name in ("alice", "bob")}
    table = TokenTable({name: digest(t) for name, t in users.items()})
    server, port = serve(chip, address="127.0.0.1:0", tokens=table, lease_ttl_s=2.0)  # 8 workers: 6 wait
    address = f"127.0.0.1:{port}"
    print("waiters:", flush=True)
    result["waiters"] = waiters(address, users, args.waiters, low)
    token = users["bob"]
    print(result["waiters"], flush=True)
    print("bad fields:", flush=True)
    result["bad_fields"] = bad_fields(address, token)
    server.stop(0)
    write_json("chip_server_soak.json", result)


if __name__ == "__main__":
    main()
