"""The meshcat server (127.0.0.1 only), its zmq client, and the live view (what reaches the server's scene)."""

from __future__ import annotations

import io
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.runtime.log import RunDirectory, RunLogWriter, read_run
from hiercon_mj.viz.live import LiveView, LogTee
from hiercon_mj.viz.scene import ROOT
from hiercon_mj.viz.server import MeshcatServer, ViewerError, ZmqWindow, decode_static_html

WS = grid_workspace(2, 3, labels={"c11": "a", "c23": "b"})
ROBOTS = ["elisa1", "elisa2"]


@pytest.fixture(scope="module")
def server():
    with MeshcatServer() as s:
        yield s


def float_array(value) -> np.ndarray:
    """A meshcat number array: a msgpack Ext (typed array, float32) or a plain list."""
    data = getattr(value, "data", value)
    if isinstance(data, bytes | bytearray):
        return np.frombuffer(data, dtype=np.float32).astype(float)
    return np.asarray(data, dtype=float)


def last_transform(commands: list[dict], path: str) -> np.ndarray:
    """The last 4 x 4 transform set on ``path`` (meshcat sends column-major)."""
    tf = [c for c in commands if c.get("type") == "set_transform" and c.get("path") == path]
    assert tf, f"no transform for {path}"
    return float_array(tf[-1]["matrix"]).reshape(4, 4).T


def _local_ip() -> str | None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("192.0.2.1", 9))  # TEST-NET address: no packet is sent for a UDP connect
        ip = s.getsockname()[0]
    except OSError:
        return None
    finally:
        s.close()
    return None if ip.startswith("127.") else ip


def test_server_listens_on_loopback_only(server):
    assert server.web_url.startswith("http://127.0.0.1:") and server.zmq_url.startswith("tcp://127.0.0.1:")
    web_port = int(server.web_url.split(":")[2].split("/")[0])
    zmq_port = int(server.zmq_url.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", web_port), timeout=2):
        pass
    ip = _local_ip()
    if ip is None:
        pytest.skip("this machine has no non-loopback IPv4 address to probe")
    for port in (web_port, zmq_port):
        with pytest.raises(OSError):
            socket.create_connection((ip, port), timeout=2).close()


def test_server_start_cost_is_reported():
    with MeshcatServer() as s:
        assert 0 < s.start_s < 20 and s.running()
        pid = s.pid
    assert not s.running() and pid > 0


def test_batch_is_one_request_and_applies_in_order(server):
    import meshcat
    import meshcat.geometry as mg

    win = server.window()
    vis = meshcat.Visualizer(window=win)
    before = win.requests
    with win.batch():
        vis["batch/a"].set_object(mg.Box([1, 1, 1]))
        vis["batch/a"].set_transform(np.diag([1.0, 1.0, 1.0, 1.0]))
        vis["batch/a"].set_transform(np.array([[1.0, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]))
    assert win.requests == before + 1
    M = last_transform(decode_static_html(vis.static_html()), "/meshcat/batch/a")
    np.testing.assert_allclose(M[0, 3], 0.5)  # the last transform of the batch won
    vis["batch"].delete()
    win.close()


def test_dead_server_raises_viewer_error_not_a_hang():
    s = MeshcatServer()
    win = ZmqWindow(s.zmq_url, s.web_url, timeout_ms=300)
    s.close()
    t0 = time.monotonic()
    with pytest.raises(ViewerError, match="did not answer"):
        win.get_scene()
    assert time.monotonic() - t0 < 5
    with pytest.raises(ViewerError, match="earlier"):
        win.get_scene()
    win.close()


def test_live_view_draws_poses_references_plan_and_horizon(server):
    view = LiveView(WS, ROBOTS, server=server, out=None)
    view.on_plan({"elisa1": ["c11", "c12", "c13"], "elisa2": ["c13", "c23"]})
    horizon = np.array([[0.1 + 0.02 * k, 0.1, 0.0, 0.0] for k in range(6)])
    view.on_mpc("elisa1", horizon)
    view.update(1.0, {"elisa1": (0.2, 0.15, 0.7), "elisa2": (0.6, 0.3, -2.0)}, {"elisa1": (0.25, 0.16)})
    assert view.flush(timeout=10)
    cmds = decode_static_html(view.vis.static_html())
    M = last_transform(cmds, f"/meshcat/{ROOT}/robots/elisa2")
    np.testing.assert_allclose(M[:2, 3], [0.6, 0.3], atol=1e-6)
    np.testing.assert_allclose(np.arctan2(M[1, 0], M[0, 0]), -2.0, atol=1e-6)
    R = last_transform(cmds, f"/meshcat/{ROOT}/reference/elisa1")
    np.testing.assert_allclose(R[:2, 3], [0.25, 0.16], atol=1e-6)
    paths = {c.get("path") for c in cmds if c.get("type") == "set_object"}
    assert f"/meshcat/{ROOT}/plan/elisa1/s0" in paths and f"/meshcat/{ROOT}/plan/elisa1/s1" in paths
    assert f"/meshcat/{ROOT}/mpc/elisa1/line" in paths
    line = next(c for c in cmds if c.get("path") == f"/meshcat/{ROOT}/mpc/elisa1/line")
    pos = line["object"]["geometries"][0]["data"]["attributes"]["position"]
    xyz = float_array(pos["array"]).reshape(-1, 3)
    np.testing.assert_allclose(xyz[:, :2], horizon[:, :2], atol=1e-6)
    assert view.stats.draws >= 1 and view.stats.requests >= 2
    view.close()


def test_rate_limit_bounds_the_draws(server):
    view = LiveView(WS, ROBOTS, server=server, out=None, max_rate_hz=5.0, threaded=False)
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < 0.5:
        view.update(0.0, {"elisa1": (0.1, 0.1, float(n))})
        n += 1
    elapsed = time.perf_counter() - t0
    assert n > 100
    assert 1 <= view.stats.draws <= int(elapsed * 5.0) + 1
    view.close()


def test_threaded_view_never_blocks_the_caller_on_a_dead_server():
    s = MeshcatServer()
    buf = io.StringIO()
    view = LiveView(WS, ROBOTS, server=s, out=buf, max_rate_hz=50.0)
    view._window._socket.setsockopt(__import__("zmq").RCVTIMEO, 300)
    s.close()
    t0 = time.perf_counter()
    for k in range(2000):
        view.update(0.01 * k, {"elisa1": (0.1, 0.1, 0.0)})
    assert time.perf_counter() - t0 < 1.0  # the caller only stores data
    deadline = time.monotonic() + 10
    while view.enabled and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not view.enabled and "turned off" in buf.getvalue()
    view.close()


def test_log_tee_writes_the_log_and_feeds_the_view(server, tmp_path):
    view = LiveView(WS, ROBOTS, server=server, out=None)
    rd = RunDirectory(tmp_path / "r").create()
    with LogTee(RunLogWriter(rd.log), view) as log:
        log.write("/plan", 0.0, {"event": "initial", "success": True,
                                 "robots": {"elisa1": {"prefix": ["c11"], "suffix": ["c12"]}}})
        log.write_robot("elisa1", "pose_true", 0.5, {"x": 0.3, "y": 0.2, "theta": 0.1})
        log.write_robot("elisa1", "estimate", 0.5, {"x": 9.0, "y": 9.0, "theta": 0.0})  # truth wins
        log.write_robot("elisa2", "estimate", 0.5, {"x": 0.55, "y": 0.35, "theta": 0.0})  # no truth: used
        log.write_robot("elisa1", "mpc", 0.5, {"success": True, "states": np.zeros((3, 4))})
        assert log.message_count == 5
    assert view.flush(timeout=10)
    assert len(read_run(rd.root).topic("/plan")) == 1
    cmds = decode_static_html(view.vis.static_html())
    np.testing.assert_allclose(last_transform(cmds, f"/meshcat/{ROOT}/robots/elisa1")[:2, 3], [0.3, 0.2], atol=1e-6)
    np.testing.assert_allclose(last_transform(cmds, f"/meshcat/{ROOT}/robots/elisa2")[:2, 3], [0.55, 0.35],
                               atol=1e-6)
    assert any(c.get("path") == f"/meshcat/{ROOT}/plan/elisa1/s0" for c in cmds)
    view.close()


def test_bad_rate_is_named(server):
    with pytest.raises(ValueError, match="max_rate_hz"):
        LiveView(WS, ROBOTS, server=server, out=None, max_rate_hz=0)


def test_log_tee_without_a_writer_feeds_only_the_view(server):
    view = LiveView(WS, ROBOTS, server=server, out=None)
    tee = LogTee(None, view)
    tee.write_robot("elisa2", "pose_true", 0.1, {"x": 0.44, "y": 0.33, "theta": 0.0})
    assert tee.message_count == 1 and not tee.closed
    tee.close()
    assert tee.closed
    with pytest.raises(ValueError, match="closed"):
        tee.write("/plan", 0.2, {})
    assert view.flush(timeout=10)
    cmds = decode_static_html(view.vis.static_html())
    np.testing.assert_allclose(last_transform(cmds, f"/meshcat/{ROOT}/robots/elisa2")[:2, 3], [0.44, 0.33],
                               atol=1e-6)
    view.close()


def test_hold_keeps_the_scene_until_the_timeout(server):
    buf = io.StringIO()
    view = LiveView(WS, ROBOTS, server=server, out=buf)
    view.update(0.0, {"elisa1": (0.2, 0.2, 0.0)})
    t0 = time.monotonic()
    view.hold(timeout=0.3)
    assert 0.25 < time.monotonic() - t0 < 5 and "stays at http://127.0.0.1:" in buf.getvalue()
    cmds = decode_static_html(view.vis.static_html())  # drawn before the wait
    np.testing.assert_allclose(last_transform(cmds, f"/meshcat/{ROOT}/robots/elisa1")[:2, 3], [0.2, 0.2], atol=1e-6)
    view.close()


@pytest.mark.slow
def test_server_exits_when_its_parent_dies_uncleanly():
    import os
    import subprocess
    import sys

    code = ("import os, sys\nfrom hiercon_mj.viz.server import MeshcatServer\n"
            "s = MeshcatServer()\nprint(s.pid, flush=True)\nos._exit(0)\n")  # no close(), no atexit
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        try:  # exited but not yet reaped (PID 1 of a container may be slow to reap): a zombie counts
            if Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                return
        except OSError:
            return
        time.sleep(0.2)
    os.kill(pid, 9)  # do not leave it behind, then fail
    pytest.fail(f"the meshcat server {pid} outlived its parent")
