"""Episodes travel over the Zenoh bus (hermetic unix-socket endpoint) and are recorded back bit-exact."""

from __future__ import annotations

import subprocess
import time

import numpy as np

from replay import open_log
from replay.validate import validate
from tests.conftest import run_cli, vptwin_exe, write_episode
from vptwin_rt.bus.play import BusPublisher, play_log
from vptwin_rt.bus.record import record_from_bus
from vptwin_rt.bus.session import config, key_for, open_session, topic_of


def test_config_is_hermetic():
    cfg = config(listen=["tcp/127.0.0.1:7447"])
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    assert cfg.get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert topic_of("s1", key_for("s1", "/camera/third_view/image")) == "/camera/third_view/image"


def test_play_then_record_in_process(tmp_path):
    src = write_episode(tmp_path / "src" / "ep_a.mcap", n=12, seeds=2)
    endpoint = f"unixsock-stream/{tmp_path}/bus.sock"
    with open_session(listen=[endpoint]) as a, open_session(connect=[endpoint]) as b:
        import threading

        result = {}
        rec = threading.Thread(target=lambda: result.update(
            r=record_from_bus(b, "test", tmp_path / "out", episodes=1, idle_timeout_s=20)))
        rec.start()
        pub = BusPublisher(a, "test")
        pub.wait_for_subscriber(10)
        sent = play_log(pub, src, rate=0)
        rec.join(timeout=60)
        pub.close()
    recording = result["r"]
    assert sent > 0 and len(recording.written) == 1
    out = recording.written[0]
    assert validate(out) == []
    original, copy = open_log(src), open_log(out)
    assert copy.meta == original.meta
    assert np.array_equal(copy.frames()[1], original.frames()[1])
    assert np.array_equal(copy.frames()[0], original.frames()[0])
    assert np.array_equal(copy.actions()[1], original.actions()[1])
    assert copy.seed_ids() == [0, 1] and copy.seed_params(1) == original.seed_params(1)


def test_bus_cli_two_processes(tmp_path):
    src = write_episode(tmp_path / "ep_b.mcap", n=8)
    endpoint = f"unixsock-stream/{tmp_path}/cli.sock"
    recorder = subprocess.Popen([*vptwin_exe(), "bus", "record", "--listen", endpoint, "--out", tmp_path / "rec",
                                 "--episodes", "1", "--idle-timeout", "60"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)
    player = run_cli("bus", "play", src, "--connect", endpoint, "--rate", "0", "--wait", "30")
    out, err = recorder.communicate(timeout=90)
    assert player.returncode == 0, player.stderr
    assert recorder.returncode == 0, err
    assert (tmp_path / "rec" / "ep_b.mcap").exists()
    assert run_cli("log", "validate", tmp_path / "rec" / "ep_b.mcap").returncode == 0


def test_bad_endpoint_is_one_line(episode):
    result = run_cli("bus", "play", episode, "--connect", "127.0.0.1:7447")
    assert result.returncode == 1 and "must look like tcp/" in result.stderr and "Traceback" not in result.stderr
