"""The chip service against a lab's faults and a caller with a valid token, on loopback: a port in use
is an error, plain text on a network address needs --insecure, weak tokens and token files others can
read are refused, every bad field of a call is INVALID_ARGUMENT naming it, and a stopping server ends
its waiting calls with UNAVAILABLE at once."""

from __future__ import annotations

import math
import re
import threading
import time

import grpc
import numpy as np
import pytest

from sb3_photonic_snn.photonics import BackendError, SimulatedChip
from sb3_photonic_snn.remote import RemoteChip, serve
from sb3_photonic_snn.remote import chip_service_pb2 as pb
from sb3_photonic_snn.remote.server import MAX_INPUT, MAX_ROWS, SERVICE, TOKEN_BITS, token_bits

TOKEN = "t0ken-for-the-tests-0123"


@pytest.fixture
def served():
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    server, port = serve(chip, TOKEN, "127.0.0.1:0", lease_ttl_s=5.0, max_wait_s=30.0)
    yield chip, f"127.0.0.1:{port}", server
    server.stop(0)


def _call(address: str, method: str, request, metadata=(), timeout: float = 10.0):
    """One raw call, as any gRPC client in any language could make it."""
    channel = grpc.insecure_channel(address)
    try:
        fn = channel.unary_unary(
            f"/{SERVICE}/{method}", request_serializer=lambda m: m.SerializeToString(),
            response_deserializer=pb.Empty.FromString if method != "Measure" else pb.Batch.FromString,
        )  # fmt: skip
        return fn(request, metadata=(("authorization", f"Bearer {TOKEN}"), *metadata), timeout=timeout)
    finally:
        channel.close()


def test_a_second_server_on_the_same_port_is_refused(served):
    chip, address, _ = served
    with pytest.raises(OSError, match=r"cannot listen on 127\.0\.0\.1:.*in use"):
        serve(chip, TOKEN, address)


@pytest.mark.parametrize("host", ["0.0.0.0", "192.0.2.7", "[::]"])
def test_plain_text_on_a_network_address_needs_insecure(host):
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    expected = f"^plain text on {re.escape(host)} would send the token in clear"
    with pytest.raises(ValueError, match=expected):
        serve(chip, TOKEN, f"{host}:0")


def test_plain_text_on_every_loopback_name_is_allowed_and_insecure_opens_the_network():
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    for host in ("127.0.0.1", "localhost", "[::1]", "127.5.5.5"):
        server, port = serve(chip, TOKEN, f"{host}:0")
        assert port > 0
        server.stop(0)
    server, port = serve(chip, TOKEN, "0.0.0.0:0", insecure=True)  # asked for by name
    assert port > 0
    server.stop(0)


@pytest.mark.parametrize(
    "token, bits",
    [("a" * 40, math.log2(26)), ("0123456789abcdef", 16 * math.log2(36)), ("Ab3" * 10, 3 * math.log2(62))],
    ids=["one-character", "16-hex-like", "repeated"],
)
def test_a_token_under_128_bits_is_refused_with_the_fix(token, bits):
    assert token_bits(token) == pytest.approx(bits)
    with pytest.raises(ValueError, match=r"bits of entropy, under the 128 needed: make one with: python -c"):
        serve(SimulatedChip("paper", 4, "ideal", seed=0), token, "127.0.0.1:0")


def test_a_generated_token_passes():
    import secrets

    assert (
        token_bits(secrets.token_urlsafe(32)) >= TOKEN_BITS
        and token_bits(secrets.token_hex(16)) >= TOKEN_BITS
    )


def test_the_command_refuses_a_token_file_others_can_read(tmp_path, capsys):
    from sb3_photonic_snn.cli import chip_server

    path = tmp_path / "TOKEN"
    path.write_text(TOKEN + "\n")
    path.chmod(0o644)
    code = chip_server.main(["--simulated", "paper:4:ideal:0", "--token-file", str(path), "--port", "0"])
    assert code == 2 and f"readable by others: chmod 600 {path}" in capsys.readouterr().err
    path.chmod(0o600)
    path.write_text("short-token\n")
    code = chip_server.main(["--simulated", "paper:4:ideal:0", "--token-file", str(path), "--port", "0"])
    assert code == 2 and "under the 128 needed" in capsys.readouterr().err


@pytest.mark.parametrize("wait", ["nan", "inf", "-1", "soon"])
def test_a_lease_wait_that_is_no_finite_number_of_seconds_is_invalid(served, wait):
    chip, address, _ = served
    start = time.process_time()
    with pytest.raises(grpc.RpcError) as caught:
        _call(address, "SetVoltages", pb.Voltages(values=chip.get_voltages().tolist()),
              metadata=(("x-lease-wait-s", wait),))  # fmt: skip
    assert caught.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert caught.value.details().startswith("x-lease-wait-s must be a finite number of seconds >= 0")
    assert time.process_time() - start < 1.0  # answered at once, no core left spinning


@pytest.mark.parametrize(
    "rows, values, field",
    [(2, [math.nan] * 8, "Batch.data"), (1, [math.inf, 0, 0, 0], "Batch.data"),
     (1, [MAX_INPUT * 10, 0, 0, 0], "Batch.data"), (0, [], "Batch: inputs must be"),
     (MAX_ROWS + 1, None, "Batch: inputs must be")],
    ids=["nan", "inf", "huge", "no-rows", "too-many-rows"],
)  # fmt: skip
def test_a_measure_batch_out_of_range_is_invalid_and_shows_no_internals(served, rows, values, field):
    _, address, _ = served
    data = b"" if values is None else np.asarray(values, dtype="<f8").tobytes()
    with pytest.raises(grpc.RpcError) as caught:
        _call(address, "Measure", pb.Batch(rows=rows, cols=4, data=data))
    assert caught.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert caught.value.details().startswith(field) and "Traceback" not in caught.value.details()


def test_a_stopping_server_ends_its_waiting_calls_with_unavailable_within_a_second(served):
    chip, address, server = served
    holder = RemoteChip(address, token=TOKEN, client_id="holder")
    holder.set_voltages(chip.voltage_bounds[0] + 1.0)
    codes = []

    def wait_for_it():
        try:
            _call(address, "SetVoltages", pb.Voltages(values=chip.get_voltages().tolist()),
                  metadata=(("x-client-id", "waiter"), ("x-lease-wait-s", "25")), timeout=30)  # fmt: skip
        except grpc.RpcError as err:
            codes.append(err.code())

    waiters = [threading.Thread(target=wait_for_it) for _ in range(3)]
    for t in waiters:
        t.start()
    time.sleep(0.5)  # all three waiting on the holder's lease
    start = time.monotonic()
    server.stop(grace=5).wait()
    for t in waiters:
        t.join()
    assert time.monotonic() - start < 1.0
    assert codes == [grpc.StatusCode.UNAVAILABLE] * 3
    with pytest.raises(BackendError):
        RemoteChip(address, token=TOKEN, retries=0).n_inputs  # noqa: B018 - the server is gone


def test_a_client_waits_out_a_restart_longer_than_a_few_pauses(served, monkeypatch):
    chip, address, server = served
    client = RemoteChip(address, token=TOKEN, timeout_s=1.0)  # the default budget: 30 s of retries
    server.stop(0).wait()
    port = int(address.rsplit(":", 1)[1])
    restarted = []
    later = threading.Timer(4.0, lambda: restarted.append(serve(chip, TOKEN, f"127.0.0.1:{port}")[0]))
    later.start()
    start = time.monotonic()
    try:
        assert client.get_voltages().shape == (chip.n_controls,)  # answered by the restarted server
        assert 4.0 <= time.monotonic() - start < 15.0
    finally:
        later.join()
        for s in restarted:
            s.stop(0)


def test_the_retry_budget_bounds_a_call_to_a_server_that_stays_down(served):
    _, address, server = served
    client = RemoteChip(address, token=TOKEN, timeout_s=0.5, retry_budget_s=1.5)
    server.stop(0).wait()
    start = time.monotonic()
    with pytest.raises(BackendError, match=r"UNAVAILABLE: .*\(after [2-9] tries\)"):
        client.get_voltages()
    assert time.monotonic() - start < 5.0


def test_the_client_waits_less_than_a_lease_lasts_and_the_commands_set_its_calls(served, monkeypatch):
    import inspect

    from sb3_photonic_snn.cli import evaluate
    from sb3_photonic_snn.cli.common import remote_kwargs
    from sb3_photonic_snn.pipeline.chips import chip_from_flag
    from sb3_photonic_snn.remote.server import ChipServicer

    wait = inspect.signature(RemoteChip).parameters["lease_wait_s"].default
    assert wait < inspect.signature(ChipServicer).parameters["lease_ttl_s"].default
    args = evaluate.parse_args(["--model", "m.zip", "--out", "r", "--timeout", "3", "--retries", "2",
                                "--lease-wait", "5"])  # fmt: skip
    assert remote_kwargs(args) == {"timeout_s": 3.0, "retries": 2, "lease_wait_s": 5.0}
    assert remote_kwargs(evaluate.parse_args(["--model", "m.zip", "--out", "r"])) == {}
    _, address, _ = served
    monkeypatch.setenv("SB3_PHOTONIC_CHIP_TOKEN", TOKEN)
    remote = chip_from_flag(f"grpc://{address}", **remote_kwargs(args))
    assert (remote.timeout_s, remote.retries, remote.lease_wait_s) == (3.0, 2, 5.0)


def test_each_clients_setting_survives_a_restart_and_no_client_measures_anothers(tmp_path):
    state = tmp_path / "state.json"
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    server, port = serve(chip, TOKEN, "127.0.0.1:0", lease_ttl_s=0.3, state_file=state)
    address = f"127.0.0.1:{port}"
    low = chip.voltage_bounds[0]
    mine = {"alice": low + 1.0, "bob": low + 2.5}
    clients = {name: RemoteChip(address, token=TOKEN, client_id=name, lease_wait_s=2.0) for name in mine}
    for name, v in mine.items():
        clients[name].set_voltages(v)
        time.sleep(0.4)  # the lease runs out: the next client takes it
    server.stop(0).wait()
    fresh = SimulatedChip("paper", 4, "ideal", seed=0)  # the restarted server's chip, as powered up
    server, _ = serve(fresh, TOKEN, address, lease_ttl_s=0.3, state_file=state)
    try:
        for name in ("alice", "bob", "alice"):
            reading = clients[name].measure(np.eye(4))
            expected = SimulatedChip("paper", 4, "ideal", seed=0)
            expected.set_voltages(mine[name])
            np.testing.assert_allclose(reading, expected.measure(np.eye(4)), atol=1e-12)
            time.sleep(0.4)
    finally:
        server.stop(0)


def test_the_server_keeps_the_settings_of_its_most_recent_clients_only(monkeypatch):
    from sb3_photonic_snn.remote import server as server_module

    monkeypatch.setattr(server_module, "MAX_CLIENTS", 3)
    servicer = server_module.ChipServicer(SimulatedChip("paper", 4, "ideal", seed=0))
    for k in range(5):
        servicer._remember(f"c{k}", np.full(servicer.lo.shape, float(k)))
    servicer._remember("c2", np.zeros(servicer.lo.shape))  # used again: the most recent now
    assert list(servicer.last) == ["c3", "c4", "c2"]


@pytest.mark.parametrize(
    "given",
    [TOKEN[:-1], TOKEN + "x", TOKEN[:-1] + "4", TOKEN.upper(), TOKEN[:8], "", f" {TOKEN}", TOKEN[1:]],
    ids=["prefix", "longer", "last-char", "case", "first-8", "empty", "leading-space", "suffix"],
)
def test_every_near_miss_of_the_token_is_refused(served, given):
    _, address, _ = served
    channel = grpc.insecure_channel(address)
    try:
        call = channel.unary_unary(f"/{SERVICE}/GetSizes", request_serializer=lambda m: m.SerializeToString(),
                                   response_deserializer=pb.Sizes.FromString)  # fmt: skip
        with pytest.raises(grpc.RpcError) as caught:
            call(pb.Empty(), metadata=(("authorization", f"Bearer {given}"),), timeout=5)
        assert caught.value.code() == grpc.StatusCode.UNAUTHENTICATED
        assert call(pb.Empty(), metadata=(("authorization", f"Bearer {TOKEN}"),), timeout=5).n_inputs == 4
    finally:
        channel.close()


def test_closing_a_client_gives_its_lease_back(served):
    chip, address, _ = served
    holder = RemoteChip(address, token=TOKEN, client_id="holder")
    holder.set_voltages(chip.voltage_bounds[0] + 1.0)
    watcher = RemoteChip(address, token=TOKEN, client_id="watcher")
    assert watcher.lease()[0] == "token"  # the shared token's one user: its process name stays its own
    holder.close()
    assert watcher.lease() == ("", 0.0)
    other = RemoteChip(address, token=TOKEN, client_id="other", lease_wait_s=0.0)
    other.set_voltages(chip.voltage_bounds[0] + 2.0)  # at once: nobody holds it


def test_train_calls_the_pipelines_chip_server_with_its_flags(served, monkeypatch):
    from sb3_photonic_snn import PhotonicSNNTD3
    from sb3_photonic_snn.cli import train
    from sb3_photonic_snn.cli.common import remote_kwargs
    from sb3_photonic_snn.pipeline import HardwareConfig
    from sb3_photonic_snn.pipeline.chips import make_chip

    _, address, _ = served
    args = train.parse_args(["--env", "Pendulum-v1", "--timeout", "3", "--retries", "2", "--lease-wait", "5"])
    assert remote_kwargs(args) == {"timeout_s": 3.0, "retries": 2, "lease_wait_s": 5.0}
    monkeypatch.setenv("SB3_PHOTONIC_CHIP_TOKEN", TOKEN)
    hw = HardwareConfig.parse({"backend": f"grpc://{address}", "mapping": "paper", "finetune_steps": 1})
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=dict(pi=[4, 4], qf=[4]))
    )
    remote = make_chip(model, hw, **remote_kwargs(args))
    assert (remote.timeout_s, remote.retries, remote.lease_wait_s) == (3.0, 2, 5.0)
