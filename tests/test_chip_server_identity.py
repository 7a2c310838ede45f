"""Who a chip server's caller is comes from the server: named tokens (a tokens file of name -> hash),
each revocable without a restart.  A second user cannot take, renew or release the first one's lease by
claiming its process name, GetLease shows the holder's user alone, and every call is logged with the
caller's user and address."""

from __future__ import annotations

import json
import logging
import secrets
import stat
import threading
import time

import grpc
import numpy as np
import pytest

from sb3_photonic_snn.cli import chip_server as cli
from sb3_photonic_snn.photonics import BackendError, SimulatedChip
from sb3_photonic_snn.remote import RemoteChip, serve
from sb3_photonic_snn.remote import chip_service_pb2 as pb
from sb3_photonic_snn.remote.server import SERVICE
from sb3_photonic_snn.remote.tokens import TokenTable, digest, issue, revoke


@pytest.fixture
def users(tmp_path):
    """A server of a typical chip for two named users, alice and bob, from a tokens file."""
    path = tmp_path / "users.json"
    tokens = {name: issue(path, name) for name in ("alice", "bob")}
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    server, port = serve(chip, address="127.0.0.1:0", tokens=TokenTable.load(path), lease_ttl_s=5.0)
    yield chip, f"127.0.0.1:{port}", tokens, path
    server.stop(0)


def _raw(address: str, method: str, token: str, client_id: str, request=None, response=pb.Empty):
    """One call as any gRPC client could make it, with a process name of the caller's choosing."""
    channel = grpc.insecure_channel(address)
    try:
        fn = channel.unary_unary(f"/{SERVICE}/{method}", request_serializer=lambda m: m.SerializeToString(),
                                 response_deserializer=response.FromString)  # fmt: skip
        metadata = (("authorization", f"Bearer {token}"), ("x-client-id", client_id), ("x-lease-wait-s", "0"))
        return fn(request or pb.Empty(), metadata=metadata, timeout=10)
    finally:
        channel.close()


def test_a_second_user_claiming_the_holders_process_name_can_neither_release_nor_program(users):
    chip, address, tokens, _ = users
    mine = chip.voltage_bounds[0] + 1.0
    alice = RemoteChip(address, token=tokens["alice"], client_id="lab-pc")
    alice.set_voltages(mine)
    _raw(address, "Release", tokens["bob"], "lab-pc")  # bob forges alice's process name
    assert alice.lease()[0] == "alice"  # still hers
    forged = pb.Voltages(values=(mine + 1.0).tolist())
    with pytest.raises(grpc.RpcError) as err:
        _raw(address, "SetVoltages", tokens["bob"], "lab-pc", forged)
    assert (
        err.value.code() == grpc.StatusCode.FAILED_PRECONDITION and "leased by 'alice'" in err.value.details()
    )
    np.testing.assert_array_equal(chip.get_voltages(), mine)
    _raw(address, "Release", tokens["alice"], "lab-pc")  # the holder's own release frees it
    assert alice.lease() == ("", 0.0)


def test_get_lease_shows_the_holders_user_and_not_its_process_name(users):
    chip, address, tokens, _ = users
    RemoteChip(address, token=tokens["alice"], client_id="secret-process-7f3a").set_voltages(
        chip.voltage_bounds[0]
    )
    holder = RemoteChip(address, token=tokens["bob"]).lease()[0]
    assert holder == "alice"


def test_a_revoked_token_is_refused_from_the_next_call_without_a_restart(users):
    _, address, tokens, path = users
    alice = RemoteChip(address, token=tokens["alice"])
    alice.measure(np.eye(4))
    revoke(path, "alice")
    with pytest.raises(BackendError, match="UNAUTHENTICATED"):
        alice.measure(np.eye(4))
    RemoteChip(address, token=tokens["bob"]).measure(np.eye(4))  # bob is unaffected
    rotated = issue(path, "alice")  # rotation: a new token for the same name
    assert rotated != tokens["alice"]
    RemoteChip(address, token=rotated).measure(np.eye(4))


@pytest.mark.parametrize("variant", ["stored_hash", "one_char_short", "one_char_more", "other_case", "empty"])
def test_every_near_miss_of_a_named_token_is_refused(users, variant):
    _, address, tokens, _ = users
    t = tokens["alice"]
    given = {
        "stored_hash": digest(t),  # what the file keeps is no token
        "one_char_short": t[:-1],
        "one_char_more": t + "x",
        "other_case": t.swapcase(),
        "empty": "",
    }[variant]
    with pytest.raises(grpc.RpcError) as err:
        _raw(address, "GetSizes", given, "p")
    assert err.value.code() == grpc.StatusCode.UNAUTHENTICATED


def test_the_tokens_file_keeps_hashes_only_is_private_and_refuses_a_second_token_for_a_name(tmp_path):
    path = tmp_path / "users.json"
    token = issue(path, "alice")
    assert token not in path.read_text()
    assert json.loads(path.read_text()) == {"alice": digest(token)}
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    with pytest.raises(ValueError, match="has a token already: --revoke alice first"):
        issue(path, "alice")
    with pytest.raises(ValueError, match="user name"):
        issue(path, "alice/../bob")
    path.chmod(0o644)
    with pytest.raises(ValueError, match=f"readable by others: chmod 600 {path}"):
        TokenTable.load(path)


def test_every_call_is_logged_with_the_callers_user_and_address(users, caplog):
    _, address, tokens, _ = users
    with caplog.at_level(logging.DEBUG, logger="sb3_photonic_snn.chip_server"):
        _raw(address, "Measure", tokens["bob"], "bench-3",
             pb.Batch(rows=1, cols=4, data=np.eye(4)[:1].astype("<f8").tobytes()), pb.Batch)  # fmt: skip
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("Measure by")]
    assert lines == [lines[0]] and "bob/bench-3" in lines[0] and "127.0.0.1" in lines[0]


def test_the_command_issues_and_revokes_users(tmp_path, capsys):
    path = tmp_path / "users.json"
    assert cli.main(["--tokens-file", str(path), "--issue", "carol"]) == 0
    token = capsys.readouterr().out.strip().splitlines()[-1]
    assert TokenTable.load(path).identify(f"Bearer {token}") == "carol"
    assert cli.main(["--tokens-file", str(path), "--revoke", "carol"]) == 0
    assert TokenTable.load(path).identify(f"Bearer {token}") is None
    assert cli.main(["--tokens-file", str(path), "--revoke", "carol"]) == 2
    assert "no user 'carol'" in capsys.readouterr().err


def test_waiters_take_the_lease_in_arrival_order(users):
    chip, address, tokens, _ = users
    holder = RemoteChip(address, token=tokens["alice"], client_id="holder")
    holder.set_voltages(chip.voltage_bounds[0])
    order: list[str] = []

    def wait_then_hold(name: str) -> None:
        c = RemoteChip(address, token=tokens["bob"], client_id=name, lease_wait_s=20.0)
        c.measure(np.eye(4))  # waits for its turn
        order.append(name)
        time.sleep(0.1)
        c.release()

    threads = []
    for name in ("first", "second", "third"):
        threads.append(threading.Thread(target=wait_then_hold, args=(name,)))
        threads[-1].start()
        time.sleep(0.3)  # each one queued before the next arrives
    holder.release()
    for t in threads:
        t.join(30)
    assert order == ["first", "second", "third"]


def test_waiters_beyond_the_bound_are_refused_at_once_and_the_holder_keeps_its_lease():
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    token = secrets.token_urlsafe(32)
    server, port = serve(chip, token, "127.0.0.1:0", workers=4, lease_ttl_s=2.0)  # 2 may wait
    address = f"127.0.0.1:{port}"
    holder = RemoteChip(address, token=token, client_id="holder")
    holder.set_voltages(chip.voltage_bounds[0])
    codes: list = []

    def waiter(k: int) -> None:
        try:
            _raw_wait(address, token, f"w{k}", wait_s=3.0)
        except grpc.RpcError as err:
            codes.append((err.code(), time.monotonic()))

    start = time.monotonic()
    threads = [threading.Thread(target=waiter, args=(k,)) for k in range(12)]
    for t in threads:
        t.start()
    answered = []
    for _ in range(15):  # the holder's calls go on while 12 try to wait (its lease lasts 2 s a call)
        answered.append(holder.measure(np.eye(4)).shape)
        time.sleep(0.2)
    for t in threads:
        t.join(30)
    server.stop(0)
    assert answered == [(4, 4)] * 15
    busy = [when - start for code, when in codes if code == grpc.StatusCode.RESOURCE_EXHAUSTED]
    timed_out = [code for code, _ in codes if code == grpc.StatusCode.FAILED_PRECONDITION]
    assert len(busy) == 10 and max(busy) < 1.5  # refused at once, not after their wait
    assert len(timed_out) == 2  # the two admitted waited their 3 s: the holder never lost the lease


def _raw_wait(address: str, token: str, client_id: str, wait_s: float) -> None:
    channel = grpc.insecure_channel(address)
    try:
        fn = channel.unary_unary(f"/{SERVICE}/Measure", request_serializer=lambda m: m.SerializeToString(),
                                 response_deserializer=pb.Batch.FromString)  # fmt: skip
        metadata = (("authorization", f"Bearer {token}"), ("x-client-id", client_id),
                    ("x-lease-wait-s", str(wait_s)))  # fmt: skip
        fn(
            pb.Batch(rows=1, cols=4, data=np.eye(4)[:1].astype("<f8").tobytes()),
            metadata=metadata,
            timeout=20,
        )
    finally:
        channel.close()


def test_a_users_calls_over_the_rate_limit_wait_for_their_bucket_to_refill():
    from sb3_photonic_snn.remote.rate import RateLimit

    now = [0.0]
    limit = RateLimit(2.0, clock=lambda: now[0])  # 2 calls/s, bursts of one second's worth: 2
    assert [limit.allow("alice") for _ in range(3)] == [True, True, False]
    assert limit.allow("bob")  # a bucket per user
    now[0] = 0.5  # half a second refills one call (2/s x 0.5 s)
    assert [limit.allow("alice") for _ in range(2)] == [True, False]
    now[0] = 10.0  # a long pause refills to the burst, not beyond
    assert [limit.allow("alice") for _ in range(3)] == [True, True, False]
    for bad in (0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="rate"):
            RateLimit(bad)
    with pytest.raises(ValueError, match="burst"):
        RateLimit(1.0, burst=0)


def test_the_server_refuses_a_user_over_its_rate_limit_and_not_the_others(tmp_path):
    path = tmp_path / "users.json"
    tokens = {name: issue(path, name) for name in ("alice", "bob")}
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    server, port = serve(chip, address="127.0.0.1:0", tokens=TokenTable.load(path), rate_limit=0.5)
    try:
        address = f"127.0.0.1:{port}"
        _raw(address, "GetSizes", tokens["alice"], "a")  # the one call of her burst
        with pytest.raises(grpc.RpcError) as err:
            _raw(address, "GetSizes", tokens["alice"], "a")
        assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED and "rate limit" in err.value.details()
        _raw(address, "GetSizes", tokens["bob"], "b")  # bob's bucket is his own
    finally:
        server.stop(0)


def test_the_rate_limit_flag_reaches_the_server(tmp_path, monkeypatch):
    import sb3_photonic_snn.remote as remote
    from sb3_photonic_snn.cli.config import ConfigError

    path = tmp_path / "users.json"
    issue(path, "alice")
    seen = {}

    def fake_serve(backend, **kwargs):  # records what the command passes, then stops it
        seen.update(kwargs)
        raise ValueError("stop here")

    monkeypatch.setattr(remote, "serve", fake_serve)
    args = cli.parse_args(["--simulated", "paper:4:ideal:0", "--tokens-file", str(path), "--rate-limit", "5"])
    with pytest.raises(ConfigError, match="stop here"):
        cli.run(args)
    assert seen["rate_limit"] == 5.0
    assert cli.parse_args(["--simulated", "paper:4:ideal:0", "--tokens-file", str(path)]).rate_limit is None
