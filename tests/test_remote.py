"""The chip service: a token on every call, server-side bounds, an exclusive lease that expires, faults
that end in a clear error, a calibration resumed after a server restart, and TLS."""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sb3_photonic_snn.calibration import spgd_calibrate
from sb3_photonic_snn.photonics import BackendError, SimulatedChip, check_backend
from sb3_photonic_snn.remote import RemoteChip, serve
from sb3_photonic_snn.remote import chip_service_pb2 as pb
from sb3_photonic_snn.remote.tokens import TokenTable, digest

TOKEN = "t0ken-for-the-tests-0123"


def _matrix(chip: SimulatedChip) -> np.ndarray:
    return chip.field_matrix().numpy()  # an ideal chip's transfer: real, exact


@pytest.fixture
def served():
    chip = SimulatedChip("paper", 4, "ideal", seed=0)  # ideal: readings are exact, so they can be compared
    server, port = serve(chip, TOKEN, "127.0.0.1:0", lease_ttl_s=0.6, max_wait_s=5.0)
    yield chip, f"127.0.0.1:{port}"
    server.stop(0)


def test_a_remote_chip_keeps_the_protocol_and_reads_what_the_chip_computes(served):
    chip, address = served
    remote = RemoteChip(address, token=TOKEN)
    check_backend(remote)
    v = chip.voltage_bounds[0] + np.linspace(0.5, 6.0, chip.n_controls)
    remote.set_voltages(v)
    np.testing.assert_array_equal(chip.get_voltages(), v)
    x = np.random.default_rng(0).uniform(-1, 1, (5, 4))
    np.testing.assert_allclose(remote.measure(x), x @ _matrix(chip).T, rtol=1e-12, atol=1e-12)
    assert remote.describe()["served"] == {**chip.describe()}
    # the served description names the mesh and the law: the model start works through the server
    assert remote.topology.n_controls == chip.n_controls and remote.phase_law == chip.phase_law
    assert remote.heater_power_w() == pytest.approx(chip.heater_power_w())


def test_a_wrong_token_is_refused_and_changes_nothing(served, caplog):
    chip, address = served
    before = chip.get_voltages()
    with pytest.raises(BackendError, match="UNAUTHENTICATED"):
        RemoteChip(address, token="not-the-token-at-all")
    refusals = [r for r in caplog.records if r.levelname == "WARNING" and "refused" in r.getMessage()]
    assert refusals and "127.0.0.1" in refusals[0].getMessage()  # logged, with the caller's address
    good = RemoteChip(address, token=TOKEN)
    good._metadata = (("authorization", "Bearer wrong"), *good._metadata[1:])  # a set with a bad token
    with pytest.raises(BackendError, match="UNAUTHENTICATED"):
        good.set_voltages(chip.voltage_bounds[0] + 1.0)
    np.testing.assert_array_equal(chip.get_voltages(), before)


def test_the_server_refuses_voltages_outside_the_bounds(served):
    chip, address = served
    remote = RemoteChip(address, token=TOKEN)
    before = chip.get_voltages()
    too_high = chip.voltage_bounds[1] + 1.0  # sent past the client's own check, as another client could
    with pytest.raises(ValueError, match="within the bounds"):
        remote._call("SetVoltages", pb.Voltages(values=too_high.tolist()), pb.Empty)
    np.testing.assert_array_equal(chip.get_voltages(), before)


def test_the_lease_is_exclusive_names_its_holder_expires_and_restores_each_clients_setting():
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    tokens = {"alice": secrets.token_urlsafe(32), "bob": secrets.token_urlsafe(32)}
    table = TokenTable({name: digest(t) for name, t in tokens.items()})
    server, port = serve(chip, address="127.0.0.1:0", tokens=table, lease_ttl_s=0.6, max_wait_s=5.0)
    address = f"127.0.0.1:{port}"
    a = RemoteChip(address, token=tokens["alice"])
    b = RemoteChip(address, token=tokens["bob"], lease_wait_s=0.1)
    va, vb = chip.voltage_bounds[0] + 1.0, chip.voltage_bounds[0] + 2.0
    a.set_voltages(va)
    with pytest.raises(BackendError, match="leased by 'alice'"):
        b.set_voltages(vb)
    np.testing.assert_array_equal(chip.get_voltages(), va)  # bob changed nothing
    time.sleep(0.7)  # alice's lease (0.6 s) expires
    b.set_voltages(vb)
    assert b.lease()[0] == "bob"
    a.lease_wait_s = 2.0
    x = np.eye(4)
    reading = a.measure(x)  # waits for bob's lease, then alice's own voltages are programmed first
    chip_a = SimulatedChip("paper", 4, "ideal", seed=0)
    chip_a.set_voltages(va)
    np.testing.assert_allclose(reading, _matrix(chip_a).T, atol=1e-12)
    a.release()
    assert a.lease() == ("", 0.0)
    server.stop(0)


def test_four_clients_one_holding_the_lease_three_waiting(served):
    chip, address = served
    holder = RemoteChip(address, token=TOKEN, client_id="holder")
    mine = chip.voltage_bounds[0] + 1.5
    holder.set_voltages(mine)
    expected = SimulatedChip("paper", 4, "ideal", seed=0)
    expected.set_voltages(mine)
    answers, refused = [], []

    def hold():
        end = time.monotonic() + 1.2
        while time.monotonic() < end:
            answers.append(holder.measure(np.eye(4)))

    def intrude(k):
        other = RemoteChip(address, token=TOKEN, client_id=f"waiting-{k}", lease_wait_s=0.3)
        try:
            other.set_voltages(chip.voltage_bounds[0] + 3.0 + k)
        except BackendError as err:
            refused.append(str(err))

    threads = [threading.Thread(target=hold)] + [
        threading.Thread(target=intrude, args=(k,)) for k in range(3)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(refused) == 3 and all("leased by 'token'" in r for r in refused)
    assert len(answers) > 10  # every accepted call answered, each on the holder's setting
    for reading in answers:
        np.testing.assert_allclose(reading, _matrix(expected).T, atol=1e-12)


def test_a_client_outlives_a_server_restart_on_the_same_port():
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    server, port = serve(chip, TOKEN, "127.0.0.1:0")
    remote = RemoteChip(f"127.0.0.1:{port}", token=TOKEN, retries=4, timeout_s=2.0)
    server.stop(0).wait()
    later = threading.Timer(0.8, lambda: holder.append(serve(chip, TOKEN, f"127.0.0.1:{port}")[0]))
    holder: list = []
    later.start()
    np.testing.assert_array_equal(remote.get_voltages(), chip.get_voltages())  # retried until it is back
    later.join()
    holder[0].stop(0).wait()  # down for good (a server still stopping cancels the call instead)
    with pytest.raises(BackendError, match="UNAVAILABLE"):
        RemoteChip(f"127.0.0.1:{port}", token=TOKEN, retries=0, timeout_s=1.0)


def _start_server(port: int, state: Path, token_file: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "sb3_photonic_snn.chip_server", "--simulated", "paper:4:typical:0",
         "--port", str(port), "--token-file", str(token_file), "--state", str(state)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = proc.stdout.readline()
    assert line.startswith("serving"), proc.stderr.read()
    return proc


@pytest.mark.slow
def test_a_server_killed_mid_calibration_gives_a_clear_error_and_the_calibration_resumes(tmp_path):
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    token_file.chmod(0o600)  # the server refuses a token file others can read
    state = tmp_path / "state.json"
    port = _free_port()
    first = _start_server(port, state, token_file)
    remote = RemoteChip(f"127.0.0.1:{port}", token=TOKEN, retries=1, timeout_s=2.0)
    w = np.random.default_rng(0).normal(size=(4, 4))

    def kill_at(step, _cos, _n):
        if step == 40:
            first.send_signal(signal.SIGKILL)
            first.wait()

    cut = spgd_calibrate(remote, w, iterations=200, init="random", seed=0, progress=kill_at)
    assert cut.error is not None and "BackendError" in cut.error and "UNAVAILABLE" in cut.error
    assert cut.stop == "error" and len(cut.cosine_history) < 200
    assert np.isfinite(cut.cosine) and cut.cosine >= max(cut.cosine_history)  # the best reading, kept
    second = _start_server(port, state, token_file)
    try:
        again = RemoteChip(f"127.0.0.1:{port}", token=TOKEN)
        kept = again.get_voltages()  # the restarted server programmed the last voltages it was sent
        assert np.all(kept >= again.voltage_bounds[0]) and not np.all(kept == again.voltage_bounds[0])
        resumed = spgd_calibrate(again, w, iterations=160, init=cut.voltages, seed=1)
        whole = spgd_calibrate(SimulatedChip("paper", 4, "typical", seed=0), w, iterations=200, init="random")
        assert resumed.error is None and resumed.cosine >= cut.cosine - 0.01
        assert resumed.cosine == pytest.approx(whole.cosine, abs=0.05)
    finally:
        second.send_signal(signal.SIGTERM)
        second.wait(10)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl to make a certificate")
def test_tls_with_a_self_signed_certificate(tmp_path):
    key, cert = tmp_path / "key.pem", tmp_path / "cert.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert),
         "-days", "1", "-subj", "/CN=localhost", "-addext", "subjectAltName=DNS:localhost"],
        check=True, capture_output=True,
    )  # fmt: skip
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    server, port = serve(chip, TOKEN, "localhost:0", tls=(key.read_bytes(), cert.read_bytes()))
    try:
        remote = RemoteChip(f"localhost:{port}", token=TOKEN, root_certificates=cert.read_bytes())
        np.testing.assert_array_equal(remote.get_voltages(), chip.get_voltages())
        with pytest.raises(BackendError):
            RemoteChip(f"localhost:{port}", token=TOKEN, retries=0, timeout_s=2.0)  # plain text: refused
    finally:
        server.stop(0)


def test_the_command_line_takes_a_chip_server_address(served, tmp_path, monkeypatch):
    from sb3_photonic_snn.pipeline.chips import chip_from_flag

    chip, address = served
    monkeypatch.setenv("SB3_PHOTONIC_CHIP_TOKEN", TOKEN)
    remote = chip_from_flag(f"grpc://{address}")
    assert isinstance(remote, RemoteChip) and remote.n_controls == chip.n_controls
    monkeypatch.delenv("SB3_PHOTONIC_CHIP_TOKEN")
    with pytest.raises(BackendError, match="needs the server's token"):
        chip_from_flag(f"grpc://{address}")
    assert os.environ.get("SB3_PHOTONIC_CHIP_CA") is None
    with pytest.raises(ValueError, match="CA certificate"):
        chip_from_flag(f"grpcs://{address}")


class _Proxy:
    """A TCP relay on loopback in front of the server that can cut every connection it carries."""

    def __init__(self, target_port: int) -> None:
        import socket

        self.target, self.links = target_port, []
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        import socket

        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.target))
            self.links += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(src, dst) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        for s in (src, dst):
            try:
                s.close()
            except OSError:
                pass

    def cut(self) -> None:
        import socket

        for s in self.links:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self.links = []

    def close(self) -> None:
        import socket

        try:
            self.listener.shutdown(socket.SHUT_RDWR)  # wakes the accepting thread: no new connections
        except OSError:
            pass
        self.listener.close()
        self.cut()


def test_a_connection_cut_by_a_proxy_reconnects_or_ends_in_a_clear_error(served):
    chip, address = served
    proxy = _Proxy(int(address.rsplit(":", 1)[1]))
    remote = RemoteChip(f"127.0.0.1:{proxy.port}", token=TOKEN, retries=4, timeout_s=2.0)
    v = chip.voltage_bounds[0] + 1.0
    remote.set_voltages(v)
    proxy.cut()  # every connection dropped; the proxy still listens
    np.testing.assert_array_equal(remote.get_voltages(), v)  # retried over a new connection
    proxy.close()  # now nothing answers there
    remote.retries = 1
    with pytest.raises(BackendError, match="UNAVAILABLE"):
        remote.get_voltages()
