"""The client against a real lifemap server (conftest.py) and against tiny local stubs for the
retry and timeout rules."""

import http.server
import json
import threading
import time

import pytest

from lifemap import Camera, Client, LifemapError, RetryPolicy


def query_of(kf, **extra):
    """A relocalization body from a stored keyframe's own features (it must localize)."""
    return dict(camera=kf["camera"], keypoints=kf["keypoints"], descriptors=kf["descriptors"], **extra)


def test_the_uploaded_session_is_stored(admin, world):
    keyframes = world["file"]["keyframes"]
    accepted = sum(len(r.accepted) for r in world["results"])
    assert accepted > 0
    handled = sum(
        len(r.accepted) + len(r.duplicates) + len(r.culled) + len(r.revisits) + len(r.saturated)
        for r in world["results"]
    )
    assert handled == len(keyframes)
    session = admin.get_session(world["map"].id, world["session"].id)
    assert session.keyframes == accepted and session.robot
    assert admin.stats(world["map"].id)["keyframes"] == accepted


def test_a_repeated_batch_is_acknowledged_not_stored_twice(admin, world):
    m, s = world["map"].id, world["session"].id
    before = admin.stats(m)["keyframes"]
    first = world["file"]["keyframes"][:3]
    again = admin.upload_keyframes(m, s, first)
    assert again.accepted == []
    assert sorted(again.duplicates) == sorted(kf["client_id"] for kf in first)
    assert admin.stats(m)["keyframes"] == before


def test_relocalize_echoes_timestamp_and_frame_id(admin, world):
    m = world["map"].id
    kf = world["file"]["keyframes"][len(world["file"]["keyframes"]) // 2]
    fix = admin.relocalize(m, **query_of(kf, timestamp=1234.5678, frame_id="cam0/frame-17 ü"))
    assert fix.localized, fix.reason
    assert (fix.timestamp, fix.frame_id) == (1234.5678, "cam0/frame-17 ü")
    assert len(fix.covariance) == 36 and len(fix.pose.position) == 3
    assert fix.pose.position == pytest.approx(kf["pose"]["position"], abs=0.05)
    # Old clients send neither and get neither back.
    plain = admin.relocalize(m, **query_of(kf))
    assert plain.localized
    assert "timestamp" not in plain.raw and "frame_id" not in plain.raw
    # A Camera object works as well as a dict.
    c = kf["camera"]
    cam = Camera(c["fx"], c["fy"], c["cx"], c["cy"], c["width"], c["height"], c.get("distortion"))
    assert admin.relocalize(m, cam, kf["keypoints"], kf["descriptors"], frame_id="x").frame_id == "x"


@pytest.mark.parametrize(
    "frame_id", ["tab\there", "new\nline", "", "x" * 129, "bidi\u202eoverride", "zero\u200bwidth"]
)
def test_a_bad_frame_id_is_422_and_records_nothing(admin, world, frame_id):
    m = world["map"].id
    kf = world["file"]["keyframes"][0]
    before = admin.stats(m)
    with pytest.raises(LifemapError) as e:
        admin.relocalize(m, **query_of(kf, frame_id=frame_id))
    assert (e.value.status, e.value.code) == (422, "invalid_frame_id")
    assert admin.stats(m) == before


def test_a_frame_id_of_128_characters_is_fine(admin, world):
    kf = world["file"]["keyframes"][0]
    fix = admin.relocalize(world["map"].id, **query_of(kf, frame_id="é" * 128))
    assert fix.frame_id == "é" * 128


def test_errors_carry_the_servers_code_and_status(server, admin, world):
    with pytest.raises(LifemapError) as e:
        admin.get_map("999999")
    assert (e.value.status, e.value.code) == (404, "map_not_found")
    with pytest.raises(LifemapError) as e:
        Client(server["url"], "lm_not-a-real-token").list_maps()
    assert (e.value.status, e.value.code) == (401, "unauthorized")
    # A robot token may relocalize but not delete the map.
    created = admin.request(
        "POST", "/v1/tokens", {"role": "robot", "maps": [world["map"].id], "name": "py-robot"}
    )
    robot = Client(server["url"], created["token"])
    kf = world["file"]["keyframes"][0]
    assert robot.relocalize(world["map"].id, **query_of(kf, frame_id="r")).frame_id == "r"
    with pytest.raises(LifemapError) as e:
        robot.delete_map(world["map"].id)
    assert (e.value.status, e.value.code) == (403, "forbidden")
    assert admin.get_map(world["map"].id).id == world["map"].id


def test_the_token_comes_from_lifemap_token(server, admin, monkeypatch):
    monkeypatch.setenv("LIFEMAP_TOKEN", server["token"])
    client = Client(server["url"])
    assert "lm_" not in repr(client)
    assert any(m.name == "py-warehouse" for m in client.list_maps())
    monkeypatch.delenv("LIFEMAP_TOKEN")
    with pytest.raises(LifemapError) as e:
        Client(server["url"]).list_maps()
    assert e.value.code == "unauthorized"


def test_jobs_and_sessions(admin, world):
    m = world["map"].id
    sessions = admin.list_sessions(m)
    assert [s.id for s in sessions] == [world["session"].id]
    job_id = admin.train_vocabulary(m, wait=False)
    job = admin.wait_for_job(job_id, timeout=120)
    assert job.state == "done" and job.kind and job.map == m


# --- retries and timeouts against a local stub


class Stub:
    """An HTTP server on loopback answering from a script: ``answers[path]`` is a list of
    ``(status, headers, body, delay)``; the last one repeats."""

    def __init__(self, answers):
        self.answers = answers
        self.hits = []
        stub = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def _answer(self):
                length = int(self.headers.get("Content-Length") or 0)
                body = self.rfile.read(length) if length else b""
                stub.hits.append((self.command, self.path, body, time.monotonic()))
                script = stub.answers[self.path]
                n = sum(1 for h in stub.hits if h[1] == self.path)
                status, headers, out, delay = script[min(n, len(script)) - 1]
                time.sleep(delay)
                try:
                    self.send_response(status)
                    for k, v in headers.items():
                        self.send_header(k, v)
                    self.send_header("Content-Length", str(len(out)))
                    self.end_headers()
                    self.wfile.write(out)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            do_GET = do_POST = do_PUT = do_DELETE = _answer

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


OVERLOADED = json.dumps({"error": {"code": "overloaded", "message": "later"}}).encode()


@pytest.fixture
def stub():
    stubs = []

    def make(answers):
        s = Stub(answers)
        stubs.append(s)
        return s

    yield make
    for s in stubs:
        s.close()


def test_a_get_is_retried_after_503_honouring_retry_after(stub):
    s = stub({"/v1/maps": [(503, {"Retry-After": "1"}, OVERLOADED, 0), (200, {}, b'{"maps": []}', 0)]})
    client = Client(s.url, "t", retry=RetryPolicy(initial_backoff=0.01))
    waits = []
    client._sleep = lambda d: (waits.append(d), time.sleep(d))
    assert client.list_maps() == []
    assert len(s.hits) == 2 and waits == [1.0]
    assert s.hits[1][3] - s.hits[0][3] >= 0.95


def test_an_upload_is_retried_with_the_same_body(stub):
    ok = json.dumps({"accepted": ["a"], "duplicates": [], "culled": [], "novel_experiences": 0}).encode()
    path = "/v1/maps/1/sessions/2/keyframes"
    s = stub({path: [(503, {"Retry-After": "0"}, OVERLOADED, 0), (200, {}, ok, 0)]})
    result = Client(s.url, "t").upload_keyframes("1", "2", [{"client_id": "a"}])
    assert result.accepted == ["a"]
    assert len(s.hits) == 2 and s.hits[0][2] == s.hits[1][2]


def test_a_merge_is_never_retried(stub):
    s = stub({"/v1/maps/1/merge": [(503, {"Retry-After": "0"}, OVERLOADED, 0)]})
    with pytest.raises(LifemapError) as e:
        Client(s.url, "t").merge("1", ["1", "2"])
    assert (e.value.status, e.value.code, e.value.retry_after) == (503, "overloaded", 0.0)
    assert len(s.hits) == 1


def test_backoff_without_retry_after_and_giving_up(stub):
    s = stub({"/v1/maps/1/stats": [(502, {}, b"<html>bad gateway</html>", 0)]})
    policy = RetryPolicy(max_retries=2, initial_backoff=0.01, max_backoff=0.02)
    with pytest.raises(LifemapError) as e:
        Client(s.url, "t", retry=policy).stats("1")
    assert (e.value.status, e.value.code) == (502, "unexpected")
    assert len(s.hits) == 3
    assert RetryPolicy().backoff(0, 1.0) == 0.2 and RetryPolicy().backoff(10, 0.0) == 2.5
    assert RetryPolicy().delay(0, LifemapError("not_found", "", 404), 0.5) is None
    assert RetryPolicy().delay(0, LifemapError("overloaded", "", 503, 60.0), 0.5) is None


def test_a_slow_answer_is_a_timeout_and_a_closed_port_a_connect_error(stub):
    s = stub({"/v1/maps": [(200, {}, b'{"maps": []}', 1.5)]})
    with pytest.raises(LifemapError) as e:
        Client(s.url, "t", timeout=0.3, retry=RetryPolicy(max_retries=0)).list_maps()
    assert e.value.code == "timeout" and e.value.status is None
    port = s.httpd.server_address[1]
    s.close()
    with pytest.raises(LifemapError) as e:
        Client(f"http://127.0.0.1:{port}", retry=RetryPolicy(max_retries=0)).list_maps()
    assert e.value.code == "connect"
