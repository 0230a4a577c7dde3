"""A real lifemap server for the tests: the binary from ``LIFEMAP_BIN`` on an ephemeral loopback
port over a database in a temporary directory, with a generated admin token
(``LIFEMAP_ADMIN_TOKEN``), and a small simulated map uploaded through this client."""

import glob
import json
import os
import socket
import subprocess
import time
import urllib.request

import pytest

from lifemap import Client


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def lifemap_bin():
    path = os.environ.get("LIFEMAP_BIN")
    if not path or not os.access(path, os.X_OK):
        pytest.fail("set LIFEMAP_BIN to a lifemap binary (e.g. target/release/lifemap)")
    return path


@pytest.fixture(scope="session")
def server(lifemap_bin, tmp_path_factory):
    work = tmp_path_factory.mktemp("lifemap")
    token = subprocess.run(
        [lifemap_bin, "token", "generate"], check=True, capture_output=True, text=True
    ).stdout.strip()
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    env = dict(os.environ, LIFEMAP_ADMIN_TOKEN=token, LIFEMAP_LOG="warn")
    env.pop("LIFEMAP_TOKEN", None)
    log = open(work / "server.log", "w")
    proc = subprocess.Popen(
        [lifemap_bin, "serve", "--db", str(work / "lifemap.db"), "--listen", f"127.0.0.1:{port}"],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                with urllib.request.urlopen(url + "/readyz", timeout=1) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                log.flush()
                pytest.fail("the server did not start: " + (work / "server.log").read_text())
            time.sleep(0.1)
        yield {"url": url, "token": token, "work": work}
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


@pytest.fixture(scope="session")
def admin(server):
    return Client(server["url"], server["token"])


@pytest.fixture(scope="session")
def world(server, admin, lifemap_bin):
    """Map ``py-warehouse``: one simulated session uploaded by this client, a trained
    vocabulary; returns the map, the session and the session file."""
    out = server["work"] / "sim"
    subprocess.run(
        [lifemap_bin, "sim", "--seed", "3", "--out", str(out), "--preset", "small", "--sessions", "day"],
        check=True,
        capture_output=True,
    )
    files = sorted(glob.glob(str(out / "session-*.json")))
    with open(files[0]) as f:
        session_file = json.load(f)
    m = admin.create_map("py-warehouse")
    session, results = admin.upload_session(m.id, session_file, batch_size=25)
    admin.train_vocabulary(m.id)
    return {"map": m, "session": session, "file": session_file, "results": results}
