"""CURVE authentication of the server's sockets: only clients with an allowed key get in or out."""

from __future__ import annotations

import json
import logging
import re
import shutil
import threading
import time
from contextlib import ExitStack, contextmanager

import pytest
import zmq

from engine_support import FPS, generated_stream, small_bundle
from tabow.engine.curve import ClientKeys, ServerKeys, generate_keys, read_pair, secure_client
from tabow.engine.server import RecognitionServer
from tabow.streamer.clip import save_clip
from tabow.streamer.errors import FormatError
from tabow.streamer.protocol import FrameMessage, HealthMessage, encode_frame
from tabow.streamer.publishers import FramePublisher
from tabow.streamer.recording import load_recording
from tabow.streamer.sources import ZmqFrameSource
from tabow.streamer.subscriber import ResultSubscriber
from tabow.tools.cli import main
from test_server import read_until

ANY_PORT = "tcp://127.0.0.1:*"


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    allowed = tmp_path_factory.mktemp("keys")
    generate_keys(allowed, ("camera", "viewer"))
    stranger = tmp_path_factory.mktemp("stranger")
    generate_keys(stranger, ("camera",))
    return allowed, stranger


@pytest.fixture
def context():
    with zmq.Context() as ctx:
        yield ctx


def socket(context, kind, address, keydir=None, name="camera"):
    sock = context.socket(kind)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVTIMEO, 100)
    if kind == zmq.SUB:
        sock.setsockopt(zmq.SUBSCRIBE, b"")
    if keydir is not None:
        secure_client(sock, keydir, name)
    sock.connect(address)
    return sock


def frames(stream, n):
    clip = generated_stream()
    return [encode_frame(FrameMessage(stream, k, k / FPS, "kinect-v1", clip.positions[k], FPS)) for k in range(n)]


def test_only_allowed_clients_send_and_receive(keys, context, caplog):
    allowed, stranger = keys
    server = RecognitionServer(small_bundle(), ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20,
                               curve_keys=allowed)
    with server.serve_in_thread():
        viewer = socket(context, zmq.SUB, server.results_address, allowed, "viewer")
        eavesdroppers = [socket(context, zmq.SUB, server.results_address),
                         socket(context, zmq.SUB, server.results_address, stranger)]
        camera = socket(context, zmq.PUB, server.frames_address, allowed, "camera")
        intruders = [socket(context, zmq.PUB, server.frames_address),
                     socket(context, zmq.PUB, server.frames_address, stranger)]
        # This server's public key, the client key of another folder.
        unlisted = context.socket(zmq.PUB)
        unlisted.linger = 0
        ClientKeys(read_pair(stranger / "clients" / "camera.key_secret"),
                   read_pair(allowed / "server.key").public).secure(unlisted)
        unlisted.connect(server.frames_address)
        intruders.append(unlisted)
        good, evil = frames("cam/0", 150), frames("intruder", 150)
        deadline = time.monotonic() + 10
        while server.health()["received"] == 0 and time.monotonic() < deadline:
            camera.send(b"frame.probe x")
            for intruder in intruders:
                intruder.send(evil[0])
            time.sleep(0.05)
        probes = server.health()["received"]
        assert probes > 0
        for k in range(150):
            camera.send(good[k])
            for intruder in intruders:
                intruder.send(evil[k])
            time.sleep(0.002)

        def done(messages):
            return any(t == "health" and p["counters"]["frames"] >= 150 for t, p in messages)

        seen = read_until(viewer, done)
        heard = [read_until(sock, lambda m: False, timeout_s=0.5) for sock in eavesdroppers]
        health = server.health()
    topics = {t for t, _ in seen}
    assert "health" in topics and "result.cam/0" in topics
    assert "result.intruder" not in topics
    assert heard == [[], []]
    assert health["received"] == probes + 150 and health["streams"] == 1
    # Each refused peer is counted by why, on both sockets, and said at WARNING once per reason and socket.
    # A peer without keys is refused for its mechanism, or hangs up first when its side saw the mismatch first.
    refused = health["refused_handshakes"]
    assert refused["wrong-server-key"] >= 1 and refused["unknown-client-key"] >= 1
    assert refused.get("no-curve", 0) + refused.get("hung-up", 0) >= 2 and set(refused) <= {
        "no-curve", "hung-up", "wrong-server-key", "unknown-client-key"}
    warnings = [r.getMessage() for r in caplog.records if r.name == "tabow.streamer.handshakes"
                and r.levelname == "WARNING"]
    # Once per reason on each socket that refused it.
    said = [(w.partition(" on the ")[0], w.partition(" on the ")[2].split()[0]) for w in warnings]
    assert len(said) == len(set(said)) and len({hint for hint, _ in said}) == len(refused)
    assert any("another server's public key" in w for w in warnings)


def test_a_server_without_keys_counts_a_client_using_them(keys, context, caplog):
    allowed, _ = keys
    server = RecognitionServer(small_bundle(), ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20)
    with server.serve_in_thread():
        camera = socket(context, zmq.PUB, server.frames_address, allowed, "camera")
        deadline = time.monotonic() + 10
        while not server.health()["refused_handshakes"] and time.monotonic() < deadline:
            camera.send(frames("cam/0", 1)[0])
            time.sleep(0.05)
        health = server.health()
    # Refused for its mechanism, or it hung up first, its side having seen the mismatch first.
    assert health["refused_handshakes"] and set(health["refused_handshakes"]) <= {"curve-peer", "hung-up"}
    assert health["received"] == 0
    assert "started without --curve-keys" in caplog.text


def test_keys_command_writes_a_usable_directory(tmp_path, capsys):
    assert main(["keys", str(tmp_path / "k"), "--clients", "cam1", "cam2"]) == 0
    loaded = ServerKeys.load(tmp_path / "k")
    assert len(loaded.pair.public) == 40 and loaded.pair.secret is not None
    assert sorted(p.name for p in loaded.clients_dir.glob("*.key")) == ["cam1.key", "cam2.key"]
    assert read_pair(tmp_path / "k" / "clients" / "cam1.key").secret is None
    assert (tmp_path / "k" / "server.key_secret").stat().st_mode & 0o077 == 0


def test_bad_key_directories_are_refused_with_the_file_named(tmp_path):
    with pytest.raises(FormatError, match="server.key_secret.*not found"):
        ServerKeys.load(tmp_path)
    generate_keys(tmp_path, ())
    with pytest.raises(FormatError, match="clients.*no allowed client keys"):
        ServerKeys.load(tmp_path)
    (tmp_path / "clients" / "broken.key").write_text("metadata\ncurve\n    public-key = \"short\"\n")
    with pytest.raises(FormatError, match="broken.key"):
        ServerKeys.load(tmp_path)


def test_tabow_replay_and_listen_reach_a_curve_server_with_their_keys(keys, tmp_path, capsys):
    allowed, _ = keys
    recording = tmp_path / "stream.npz"
    save_clip(recording, generated_stream())
    server = RecognitionServer(small_bundle(), ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20,
                               curve_keys=allowed)
    with server.serve_in_thread():
        listen = ["listen", server.results_address, "--json", "--topics", "result.", "--count", "5",
                  "--timeout", "30", "--curve-keys", str(allowed), "--client", "viewer"]
        listener = threading.Thread(target=main, args=(listen,))
        listener.start()
        time.sleep(0.5)
        assert main(["replay", str(recording), "--to", server.frames_address, "--speed", "4", "--stream", "cam/0",
                     "--curve-keys", str(allowed), "--client", "camera"]) == 0
        listener.join(30)
    results = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(results) == 5
    assert {r["topic"] for r in results} == {"result.cam/0"} and {r["stream"] for r in results} == {"cam/0"}
    assert all(isinstance(r["seq"], int) and 0.0 <= r["confidence"] <= 1.0 for r in results)


def test_clients_without_their_key_files_are_refused_with_the_file_named(tmp_path, capsys):
    assert main(["listen", "--curve-keys", str(tmp_path), "--timeout", "0.1"]) == 2
    assert re.fullmatch(r"tabow listen: .*server.key: CURVE certificate not found.*\n", capsys.readouterr().err)
    generate_keys(tmp_path, ("camera",))
    assert main(["replay", "generated", "--curve-keys", str(tmp_path), "--client", "viewer"]) == 2
    assert "tabow replay: " in (err := capsys.readouterr().err)
    assert "clients/viewer.key_secret: CURVE certificate not found" in err
    with pytest.raises(SystemExit) as refused:
        main(["camera", "--curve-keys", str(tmp_path), "--client", "server"])
    assert refused.value.code == 2
    assert capsys.readouterr().err.startswith("tabow camera: key name 'server'")


def free_endpoint() -> str:
    with zmq.Context() as ctx, ctx.socket(zmq.PUB) as probe:
        probe.bind(ANY_PORT)
        return probe.getsockopt_string(zmq.LAST_ENDPOINT)


def test_tabow_record_with_server_keys_takes_frames_only_from_allowed_clients(keys, context, tmp_path, caplog):
    allowed, stranger = keys
    source, out, endpoint = tmp_path / "stream.npz", tmp_path / "recorded.npz", free_endpoint()
    save_clip(source, generated_stream())
    recorder = threading.Thread(target=main, args=(["record", endpoint, str(out), "--curve-keys", str(allowed),
                                                    "--idle-timeout", "5"],))
    recorder.start()
    time.sleep(0.5)
    # The intruder knows the server's public key, but its own key is not among the allowed clients'.
    unknown = ClientKeys(read_pair(stranger / "clients" / "camera.key_secret"),
                         read_pair(allowed / "server.key").public)
    with context.socket(zmq.PUB) as intruder:
        intruder.setsockopt(zmq.LINGER, 0)
        unknown.secure(intruder)
        intruder.connect(endpoint)
        for _ in range(20):
            for message in frames("intruder", 5):
                intruder.send(message)
            time.sleep(0.02)
    assert main(["replay", str(source), "--to", endpoint, "--speed", "0", "--stream", "cam/0",
                 "--curve-keys", str(allowed), "--client", "camera"]) == 0
    recorder.join(30)
    assert not recorder.is_alive()
    (stream,) = load_recording(out)
    assert stream.stream == "cam/0" and stream.n_frames == generated_stream().n_frames
    # The refused intruder is said, as a server says it, not left to send into silence.
    assert "refused a peer whose client key is not among the allowed" in caplog.text


def test_tabow_record_refuses_a_key_folder_without_the_servers_secret(tmp_path, capsys):
    generate_keys(tmp_path / "keys", ("camera",))
    (tmp_path / "keys" / "server.key_secret").unlink()
    assert main(["record", free_endpoint(), str(tmp_path / "out.npz"), "--curve-keys", str(tmp_path / "keys")]) == 2
    assert "server.key_secret: CURVE certificate not found" in capsys.readouterr().err


def test_generating_keys_again_keeps_every_pair_already_there(tmp_path, capsys):
    from tabow.tools.cli import main

    generate_keys(tmp_path, ("camera",))
    before = {p.name: p.read_bytes() for p in tmp_path.rglob("*.key*")}
    assert main(["keys", str(tmp_path), "--clients", "camera", "viewer"]) == 0
    out, err = capsys.readouterr()
    assert out.split() == [str(tmp_path / "clients" / f"viewer.{end}") for end in ("key", "key_secret")]
    assert "kept the existing pairs of camera" in err
    after = {p.name: p.read_bytes() for p in tmp_path.rglob("*.key*")}
    assert {name: after[name] for name in before} == before and "viewer.key_secret" in after


@pytest.mark.parametrize("name", ["alice@laptop", "", "a b", "server", "../evil"])
def test_keys_refuses_a_client_name_that_cannot_name_its_files_before_making_any(tmp_path, capsys, name):
    with pytest.raises(SystemExit) as refused:
        main(["keys", str(tmp_path / "keys"), "--clients", "camera", name])
    assert refused.value.code == 2 and f"key name {name!r} must be letters" in capsys.readouterr().err
    assert not (tmp_path / "keys").exists()
    with pytest.raises(ValueError, match="key name"):
        generate_keys(tmp_path / "keys", ("camera", name))
    assert not (tmp_path / "keys").exists()


def test_keys_in_a_clients_folder_keep_the_servers_public_key(tmp_path, capsys):
    generate_keys(tmp_path / "server", ("camera",))
    client = tmp_path / "client"
    client.mkdir()
    (client / "server.key").write_bytes(original := (tmp_path / "server" / "server.key").read_bytes())
    assert main(["keys", str(client), "--clients", "camera"]) == 0
    assert (client / "server.key").read_bytes() == original and not (client / "server.key_secret").exists()
    assert "a server public key without its secret (a client's folder?)" in capsys.readouterr().err
    with pytest.raises(FormatError, match="server.key_secret.*holds only the server's public key"):
        ServerKeys.load(client)
    (client / "clients" / "camera.key_secret").unlink()
    with pytest.raises(FormatError, match="camera.key_secret: CURVE certificate not found .copy it from the server"):
        ClientKeys.load(client, "camera")


def test_secret_keys_are_never_readable_by_others_and_loose_ones_are_reported(tmp_path, caplog):
    import os

    previous = os.umask(0o022)
    try:
        written = generate_keys(tmp_path, ("camera",))
    finally:
        os.umask(previous)
    assert {p.name: p.stat().st_mode & 0o077 == 0 for p in written if p.name.endswith("_secret")} == \
           {"server.key_secret": True, "camera.key_secret": True}
    assert not [p for p in tmp_path.rglob(".*")]  # no staging folder left behind
    with caplog.at_level("WARNING", logger="tabow.engine.curve"):
        ServerKeys.load(tmp_path)
        assert not caplog.records
        (tmp_path / "server.key_secret").chmod(0o644)
        ServerKeys.load(tmp_path)
    assert "server.key_secret: secret key readable by other users (mode 644); chmod 600 it" in caplog.text


def test_a_key_that_is_not_z85_is_refused_with_the_file_named(tmp_path):
    generate_keys(tmp_path, ("camera",))
    path = tmp_path / "clients" / "camera.key_secret"
    path.write_text(re.sub(r'secret-key = "(.)', 'secret-key = "~', path.read_text()))
    with pytest.raises(FormatError, match="camera.key_secret.*40 Z85 characters"):
        ClientKeys.load(tmp_path, "camera")


def late_client(tmp_path, server_dir, name="late"):
    """A client's folder holding ``server_dir``'s public key and a pair of its own the server does not list."""
    folder = tmp_path / f"{name}-folder"
    folder.mkdir()
    shutil.copy(server_dir / "server.key", folder / "server.key")
    generate_keys(folder, (name,))
    return folder


@contextmanager
def curve_server_socket(context, server_dir, kind=zmq.PUB):
    """A socket of ``kind`` bound as the CURVE server of ``server_dir``'s keys, and its running authenticator."""
    keys = ServerKeys.load(server_dir)
    auth = keys.authenticator(context)
    try:
        with context.socket(kind) as bound:
            bound.linger = 0
            keys.secure(bound)
            bound.bind(ANY_PORT)
            yield bound, auth
    finally:
        auth.stop()


def wait_for(condition, timeout_s=15.0, step=None):
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        if step is not None:
            step()
        else:
            time.sleep(0.05)
    return condition()


def test_a_client_refused_for_its_key_gets_in_once_the_key_is_allowed_and_the_server_restarted(tmp_path, caplog):
    # libzmq never reconnects a client a server's ZAP refused: before, this one stayed silent for good.
    server_dir = tmp_path / "server"
    generate_keys(server_dir, ("camera",))
    late = late_client(tmp_path, server_dir)
    server = RecognitionServer(small_bundle(), ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20,
                               curve_keys=server_dir)
    secure = ClientKeys.load(late, "late").secure
    with ExitStack() as clients:
        with server.serve_in_thread():
            frames_at, results_at = server.frames_address, server.results_address
            publisher = clients.enter_context(FramePublisher(frames_at, secure=secure))
            results = clients.enter_context(ResultSubscriber(results_at, secure=secure))
            assert wait_for(lambda: publisher.key_refused and results.key_refused,
                            step=lambda: (publisher.has_subscribers(), results.receive(50)))
        shutil.copy(late / "clients" / "late.key", server_dir / "clients" / "late.key")
        # The same ports, the same client objects: a server restarted with the key allowed.
        server = RecognitionServer(small_bundle(), frames_at, results_at, health_interval_s=0.2, poll_ms=20,
                                   curve_keys=server_dir)
        with server.serve_in_thread():
            assert publisher.wait_for_subscribers(1, 20)
            assert isinstance(results.receive(20_000).message, HealthMessage)
            assert not publisher.key_refused and not results.key_refused
    said = [r.getMessage() for r in caplog.records if r.name == "tabow.streamer.handshakes"]
    refused = [m for m in said if "refused this client's key" in m]
    # Said once per socket however many tries were refused, and the recovery too.
    assert len(refused) == 2 and all("clients/ folder of the server's key folder" in m for m in refused)
    assert sum("admits this client's key now" in m for m in said) == 2


def test_a_connecting_recorder_refused_for_its_key_gets_in_once_the_key_is_allowed(tmp_path, context):
    server_dir = tmp_path / "server"
    generate_keys(server_dir, ("camera",))
    late = late_client(tmp_path, server_dir)
    with curve_server_socket(context, server_dir) as (bound, auth):
        with ZmqFrameSource(bound.getsockopt_string(zmq.LAST_ENDPOINT), context=context,
                            secure=ClientKeys.load(late, "late").secure) as source:
            assert wait_for(lambda: source.key_refused, step=lambda: source.receive(50))
            shutil.copy(late / "clients" / "late.key", server_dir / "clients" / "late.key")
            auth.configure_curve(domain="*", location=str(server_dir / "clients"))
            received = []

            def send_and_take():
                bound.send(frames("cam/0", 1)[0])
                if (message := source.receive(50)) is not None:
                    received.append(message)

            assert wait_for(lambda: received, step=send_and_take)
            assert not source.key_refused


def test_sighup_reads_the_allowed_keys_again_admitting_the_added_and_cutting_off_the_removed(tmp_path, capsys):
    from tabow.tools import live
    from tabow.tools.cli import build_parser

    server_dir = tmp_path / "server"
    generate_keys(server_dir, ("camera", "viewer"))
    late = late_client(tmp_path, server_dir)
    model = small_bundle().save(tmp_path / "model.npz")
    args = build_parser().parse_args(["serve", "--model", str(model), "--curve-keys", str(server_dir)])
    server = RecognitionServer(small_bundle(), ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20,
                               curve_keys=server_dir)
    with server.serve_in_thread():
        viewer = ResultSubscriber(server.results_address, secure=ClientKeys.load(server_dir, "viewer").secure)
        newcomer = ResultSubscriber(server.results_address, secure=ClientKeys.load(late, "late").secure)
        with viewer, newcomer:
            assert isinstance(viewer.receive(20_000).message, HealthMessage)
            assert wait_for(lambda: newcomer.key_refused, step=lambda: newcomer.receive(50))
            shutil.copy(late / "clients" / "late.key", server_dir / "clients" / "late.key")
            (server_dir / "clients" / "viewer.key").unlink()
            live.ModelReloads(server, args).request()  # what SIGHUP does
            assert isinstance(newcomer.receive(20_000).message, HealthMessage)
            # The revoked viewer, connected all along, is cut off and refused when it comes back.
            assert wait_for(lambda: viewer.key_refused, step=lambda: viewer.receive(50))
            while viewer.receive(100) is not None:  # what it had before the cut
                pass
            assert viewer.receive(1500) is None
            assert isinstance(newcomer.receive(5000).message, HealthMessage)
        health = server.health()
    assert health["refused_handshakes"]["unknown-client-key"] >= 2
    assert f"tabow serve: {server_dir / 'clients'} read again: added late; removed viewer; every connected " \
           "client was cut off" in capsys.readouterr().err


def test_a_revocation_keeps_a_server_on_wildcard_ipc_paths_serving_and_says_its_peers_stay(tmp_path, caplog):
    # Unbinding an ipc://* socket deletes the folder libzmq made for it: binding its path again stopped the server.
    server_dir = tmp_path / "server"
    generate_keys(server_dir, ("camera", "gone"))
    server = RecognitionServer(small_bundle(), "ipc://*", "ipc://*", health_interval_s=0.2, poll_ms=20,
                               curve_keys=server_dir)
    with server.serve_in_thread():
        camera = ResultSubscriber(server.results_address, secure=ClientKeys.load(server_dir, "camera").secure)
        with camera:
            assert isinstance(camera.receive(20_000).message, HealthMessage)
            (server_dir / "clients" / "gone.key").unlink()
            with caplog.at_level(logging.WARNING, logger="tabow.engine.server"):
                assert server.reload_keys().cuts
                assert wait_for(lambda: "cannot be bound again" in caplog.text, step=lambda: camera.receive(50))
            while camera.receive(100) is not None:
                pass
            assert isinstance(camera.receive(5000).message, HealthMessage)  # still served
    assert not server._errors


def test_a_broken_key_at_a_reload_leaves_the_allowed_clients_as_they_were(tmp_path):
    server_dir = tmp_path / "server"
    generate_keys(server_dir, ("camera",))
    server = RecognitionServer(small_bundle(), ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20,
                               curve_keys=server_dir)
    assert server.reload_keys() is None  # not running: the next run reads the folder
    with server.serve_in_thread():
        (server_dir / "clients" / "broken.key").write_text("not a certificate")
        with pytest.raises(FormatError, match="broken.key"):
            server.reload_keys()
        (server_dir / "clients" / "broken.key").unlink()
        change = server.reload_keys()
        camera = ResultSubscriber(server.results_address, secure=ClientKeys.load(server_dir, "camera").secure)
        with camera:
            assert isinstance(camera.receive(20_000).message, HealthMessage)
    assert change.describe() == "no change" and not change.cuts


def test_a_pair_whose_secret_is_not_its_public_keys_is_refused_with_the_file_named(tmp_path, keys):
    _, stranger = keys
    generate_keys(tmp_path, ("camera",))
    path = tmp_path / "clients" / "camera.key_secret"
    text = path.read_text()
    first = re.search(r'secret-key = "(.)', text)
    path.write_text(text[:first.start(1)] + ("a" if first.group(1) != "a" else "b") + text[first.end(1):])
    # Before, it loaded, and the server took its holder for a client of another server.
    with pytest.raises(FormatError, match="camera.key_secret: its secret key is not its public key's"):
        ClientKeys.load(tmp_path, "camera")
    (tmp_path / "server.key").write_bytes((stranger / "server.key").read_bytes())
    with pytest.raises(FormatError, match=r"server.key: is not the public key of server.key_secret beside it"):
        ServerKeys.load(tmp_path)


def test_a_secret_key_where_a_public_key_belongs_is_refused_with_the_file_named(keys, tmp_path):
    allowed, _ = keys
    swap = tmp_path / "swap"
    (swap / "clients").mkdir(parents=True)
    shutil.copy(allowed / "server.key_secret", swap / "server.key")  # the server's secret, handed to a client
    shutil.copy(allowed / "clients" / "camera.key_secret", swap / "clients")
    with pytest.raises(FormatError, match=r"swap/server.key: holds a secret key where only a public key belongs"):
        ClientKeys.load(swap, "camera")


def test_keys_writes_a_lost_public_file_again_from_its_secret(tmp_path, capsys):
    generate_keys(tmp_path, ("camera",))
    originals = {name: read_pair(tmp_path / name).public for name in ("server.key", "clients/camera.key")}
    for name in originals:
        (tmp_path / name).unlink()
    assert main(["keys", str(tmp_path), "--clients", "camera"]) == 0
    out, err = capsys.readouterr()
    assert out.split() == [str(tmp_path / "server.key"), str(tmp_path / "clients" / "camera.key")]
    assert f"wrote {tmp_path / 'server.key'} again from server.key_secret" in err
    assert {name: read_pair(tmp_path / name).public for name in originals} == originals
    ServerKeys.load(tmp_path)
    ClientKeys.load(tmp_path, "camera")


def test_each_sockets_refusals_are_said_and_counted_apart(keys, context, caplog):
    allowed, stranger = keys
    server = RecognitionServer(small_bundle(), ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20,
                               curve_keys=allowed)

    def said(socket_name):
        return [r.getMessage() for r in caplog.records if r.name == "tabow.streamer.handshakes"
                and f"on the {socket_name} socket" in r.getMessage()]

    with server.serve_in_thread():
        viewer = socket(context, zmq.SUB, server.results_address, stranger)
        assert wait_for(lambda: server.health()["refused_handshakes"].get("wrong-server-key", 0) >= 3)
        camera = socket(context, zmq.PUB, server.frames_address, stranger)
        # Before, the frames socket's first refusal went unsaid for 30 s: the results socket's had been said.
        assert wait_for(lambda: said("frames"))
        viewer.close()
        camera.close()
    assert said("results")[0].endswith("(1 refusal(s))") and said("frames")[0].endswith("(1 refusal(s))")
    assert all("another server's public key" in line for line in said("results") + said("frames"))


def test_client_without_curve_keys_and_record_client_without_connect_are_usage_errors(tmp_path, capsys):
    # Before, each connected plain (or bound as a server) as though --client had not been given.
    with pytest.raises(SystemExit) as refused:
        main(["listen", "--client", "cam1", "--timeout", "0.1"])
    assert refused.value.code == 2
    assert capsys.readouterr().err.startswith("tabow listen: --client cam1 needs --curve-keys DIR")
    generate_keys(tmp_path, ("cam1",))
    with pytest.raises(SystemExit) as refused:
        main(["record", free_endpoint(), str(tmp_path / "out.npz"), "--curve-keys", str(tmp_path), "--client",
              "cam1", "--duration", "0.1"])
    assert refused.value.code == 2
    assert "--client cam1 is the key record connects with (--connect)" in capsys.readouterr().err


def test_clients_hearing_nothing_from_a_curve_server_say_what_their_keys_may_be(keys, tmp_path, capsys):
    allowed, _ = keys
    late = late_client(tmp_path, allowed)
    server = RecognitionServer(small_bundle(), ANY_PORT, ANY_PORT, health_interval_s=0.2, poll_ms=20,
                               curve_keys=allowed)
    with server.serve_in_thread():
        assert main(["listen", server.results_address, "--timeout", "1"]) == 1
        assert "a server with --curve-keys ignores a listener without keys" in capsys.readouterr().err
        assert main(["listen", server.results_address, "--timeout", "2", "--curve-keys", str(late),
                     "--client", "late"]) == 1
        err = capsys.readouterr().err
        assert f"the server refused this client's key: copy {late / 'clients' / 'late.key'} into the clients/" in err
        assert main(["replay", "generated", "--to", server.frames_address, "--wait-subscribers", "2",
                     "--curve-keys", str(late), "--client", "late"]) == 1
        assert "tabow replay: no subscriber on" in (err := capsys.readouterr().err)
        assert "the server refused this client's key" in err


def test_a_camera_unheard_says_when_the_server_refused_its_key(keys, tmp_path, capsys, monkeypatch):
    from tabow.tools import live
    from tabow.tools.cli import build_parser

    allowed, _ = keys
    late = late_client(tmp_path, allowed)
    monkeypatch.setattr(live, "UNHEARD_S", 0.3)

    def slow(messages):
        for message in messages:
            time.sleep(0.2)
            yield message

    server = RecognitionServer(small_bundle(), ANY_PORT, ANY_PORT, poll_ms=20, curve_keys=allowed)
    with server.serve_in_thread():
        for folder, says in ((None, "a server with --curve-keys ignores a camera without keys"),
                             (late, "the server refused this client's key")):
            keys_args = [] if folder is None else ["--curve-keys", str(folder), "--client", "late"]
            args = build_parser().parse_args(["camera", "--to", server.frames_address, *keys_args])
            with FramePublisher(args.to, secure=live.client_keys(args), immediate=True) as publisher:
                if folder is not None:
                    assert wait_for(lambda: publisher.key_refused, step=publisher.has_subscribers)
                list(live._warn_while_unheard(slow(range(4)), publisher, args))
            assert says in capsys.readouterr().err


def test_a_connecting_recorder_whose_key_is_refused_says_so(keys, context, tmp_path, capsys):
    allowed, _ = keys
    late = late_client(tmp_path, allowed)
    with curve_server_socket(context, allowed, zmq.XPUB) as (bound, _):
        assert main(["record", bound.getsockopt_string(zmq.LAST_ENDPOINT), str(tmp_path / "out.npz"),
                     "--connect", "--curve-keys", str(late), "--client", "late", "--duration", "2"]) == 1
    err = capsys.readouterr().err
    assert "no frame came on" in err and "the server refused this client's key: copy" in err
