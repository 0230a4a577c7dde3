"""The HTTP client: urllib and json only.

Retries follow the Rust client (``lifemap-client``): only requests that are safe to repeat are
sent again — ``GET``, ``PUT``, ``DELETE`` and keyframe uploads (the server acknowledges a
keyframe whose ``client_id`` the session already has as a duplicate instead of storing it
twice). Transient failures (connect errors, timeouts, 408, 429, 502, 503, 504) are retried
with exponential backoff and jitter; a ``Retry-After`` on 429 / 503 is waited exactly. Merges,
token creation, relocalizations and every other ``POST`` are sent once.
"""

import base64
import json
import os
import random
import socket
import ssl
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

from .errors import LifemapError
from .types import BatchResult, Camera, Fix, Job, Map, Pose, Session

RETRYABLE_STATUS = frozenset({408, 429, 502, 503, 504})
SAFE_METHODS = frozenset({"GET", "HEAD", "PUT", "DELETE"})


@dataclass(frozen=True)
class RetryPolicy:
    """``max_retries`` after the first attempt; the backoff before retry ``n`` (0-based) is
    ``min(max_backoff, initial_backoff * 2**n)``, drawn uniformly from its upper half; a
    ``Retry-After`` longer than ``max_retry_after`` is not waited for."""

    max_retries: int = 3
    initial_backoff: float = 0.2
    max_backoff: float = 5.0
    max_retry_after: float = 30.0

    def backoff(self, retry: int, unit: float) -> float:
        base = min(self.max_backoff, self.initial_backoff * (2 ** min(retry, 30)))
        return base * (0.5 + 0.5 * min(max(unit, 0.0), 1.0))

    def delay(self, retry: int, error: LifemapError, unit: float) -> Optional[float]:
        """Seconds to wait before retry ``retry``, or ``None`` to give up with ``error``."""
        if retry >= self.max_retries:
            return None
        transient = error.code in ("timeout", "connect") or error.status in RETRYABLE_STATUS
        if not transient:
            return None
        if error.retry_after is not None:
            return error.retry_after if error.retry_after <= self.max_retry_after else None
        return self.backoff(retry, unit)


def _descriptors_b64(descriptors: Union[bytes, bytearray, str]) -> str:
    if isinstance(descriptors, str):
        return descriptors
    return base64.b64encode(bytes(descriptors)).decode("ascii")


class Client:
    """A lifemap server at ``base_url`` (``http://host:port`` or ``https://...``).

    ``token`` is sent as ``Authorization: Bearer``; when ``None`` it is read from the
    ``LIFEMAP_TOKEN`` environment variable (no header when that is unset too). ``timeout`` is
    the seconds a connection or a read may take. ``ssl_context`` (or ``cafile``) sets the TLS
    roots for https.
    """

    def __init__(
        self,
        base_url: str,
        token: Optional[str] = None,
        *,
        timeout: float = 30.0,
        retry: RetryPolicy = RetryPolicy(),
        ssl_context: Optional[ssl.SSLContext] = None,
        cafile: Optional[str] = None,
    ):
        self.base_url = base_url.rstrip("/")
        self.token = token if token is not None else os.environ.get("LIFEMAP_TOKEN") or None
        self.timeout = timeout
        self.retry = retry
        if ssl_context is None and cafile is not None:
            ssl_context = ssl.create_default_context(cafile=cafile)
        self._ssl = ssl_context
        self._sleep = time.sleep

    def __repr__(self) -> str:
        # Never the token.
        return f"Client({self.base_url!r})"

    # --- transport

    def _once(self, method: str, path: str, body: Optional[bytes], content_type: Optional[str]):
        headers = {"Accept": "application/json"}
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        if content_type:
            headers["Content-Type"] = content_type
        req = urllib.request.Request(self.base_url + path, data=body, method=method, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout, context=self._ssl) as res:
                return res.status, res.read()
        except urllib.error.HTTPError as e:
            try:
                text = e.read().decode("utf-8", "replace")
            except (OSError, socket.timeout) as read_error:
                raise LifemapError("timeout", str(read_error), e.code) from None
            raise _answer_error(e.code, text, e.headers.get("Retry-After")) from None
        except urllib.error.URLError as e:
            if isinstance(e.reason, (socket.timeout, TimeoutError)):
                raise LifemapError("timeout", f"no answer within {self.timeout} s") from None
            raise LifemapError("connect", str(e.reason)) from None
        except (socket.timeout, TimeoutError):
            raise LifemapError("timeout", f"no answer within {self.timeout} s") from None
        except (ConnectionError, OSError) as e:
            raise LifemapError("connect", str(e)) from None

    def request(
        self,
        method: str,
        path: str,
        json_body: Any = None,
        *,
        body: Optional[bytes] = None,
        content_type: Optional[str] = None,
        repeatable: Optional[bool] = None,
    ) -> Any:
        """One API call; the answer's JSON (``None`` for an empty body). ``repeatable``
        defaults to the method's idempotency (GET, PUT, DELETE)."""
        if json_body is not None:
            body = json.dumps(json_body).encode("utf-8")
            content_type = "application/json"
        if repeatable is None:
            repeatable = method in SAFE_METHODS
        retry = 0
        while True:
            try:
                status, raw = self._once(method, path, body, content_type)
                break
            except LifemapError as e:
                wait = self.retry.delay(retry, e, random.random()) if repeatable else None
                if wait is None:
                    raise
                self._sleep(wait)
                retry += 1
        if not raw:
            return None
        try:
            return json.loads(raw)
        except ValueError as e:
            raise LifemapError("decode", f"{e}: {raw[:200]!r}", status) from None

    # --- maps

    def list_maps(self) -> List[Map]:
        return [Map.from_json(m) for m in self.request("GET", "/v1/maps")["maps"]]

    def create_map(self, name: str) -> Map:
        return Map.from_json(self.request("POST", "/v1/maps", {"name": name}))

    def get_map(self, map_id: str) -> Map:
        return Map.from_json(self.request("GET", f"/v1/maps/{_q(map_id)}"))

    def delete_map(self, map_id: str) -> None:
        self.request("DELETE", f"/v1/maps/{_q(map_id)}")

    # --- sessions

    def create_session(
        self, map_id: str, robot: str, label: Optional[str] = None, in_map_frame: bool = False
    ) -> Session:
        body = {"robot": robot, "label": label, "in_map_frame": in_map_frame}
        return Session.from_json(self.request("POST", f"/v1/maps/{_q(map_id)}/sessions", body))

    def list_sessions(self, map_id: str) -> List[Session]:
        j = self.request("GET", f"/v1/maps/{_q(map_id)}/sessions")
        return [Session.from_json(s) for s in j["sessions"]]

    def get_session(self, map_id: str, session: str) -> Session:
        j = self.request("GET", f"/v1/maps/{_q(map_id)}/sessions/{_q(session)}")
        return Session.from_json(j)

    def close_session(self, map_id: str, session: str) -> Session:
        j = self.request("POST", f"/v1/maps/{_q(map_id)}/sessions/{_q(session)}/close")
        return Session.from_json(j)

    def upload_keyframes(
        self,
        map_id: str,
        session: str,
        keyframes: Sequence[Mapping[str, Any]],
        points: Iterable[Mapping[str, Any]] = (),
    ) -> BatchResult:
        """One batch (``KeyframeUpload`` objects as in API.md, plus the positions of the
        landmarks they first reference). Retried: the server dedupes by ``client_id``."""
        body = {"keyframes": list(keyframes), "points": list(points)}
        path = f"/v1/maps/{_q(map_id)}/sessions/{_q(session)}/keyframes"
        return BatchResult.from_json(self.request("POST", path, body, repeatable=True))

    def upload_session(
        self,
        map_id: str,
        session_file: Mapping[str, Any],
        batch_size: int = 50,
        robot: Optional[str] = None,
    ) -> Tuple[Session, List[BatchResult]]:
        """Create a session and upload a session file as ``lifemap sim`` writes it (the upload
        schema: ``keyframes`` and ``points``) in batches; each batch carries the positions of
        the landmarks its keyframes observe that no earlier batch carried."""
        session = self.create_session(
            map_id, robot or session_file.get("robot") or "robot", session_file.get("label")
        )
        results = [
            self.upload_keyframes(map_id, session.id, kfs, pts)
            for kfs, pts in batches(session_file["keyframes"], session_file.get("points", []), batch_size)
        ]
        return session, results

    # --- relocalization

    def relocalize(
        self,
        map_id: str,
        camera: Union[Camera, Mapping[str, Any]],
        keypoints: Sequence[Sequence[float]],
        descriptors: Union[bytes, bytearray, str],
        *,
        prior: Optional[Mapping[str, Any]] = None,
        session: Optional[str] = None,
        timestamp: Optional[float] = None,
        frame_id: Optional[str] = None,
    ) -> Fix:
        """``keypoints`` are ``[x, y, octave, angle_deg]``; ``descriptors`` 32 bytes per keypoint
        (or their base64). ``timestamp`` and ``frame_id`` are echoed in the fix."""
        body: Dict[str, Any] = {
            "camera": camera.to_json() if isinstance(camera, Camera) else dict(camera),
            "keypoints": [list(k) for k in keypoints],
            "descriptors": _descriptors_b64(descriptors),
        }
        for name, value in (
            ("prior", prior),
            ("session", session),
            ("timestamp", timestamp),
            ("frame_id", frame_id),
        ):
            if value is not None:
                body[name] = value
        return Fix.from_json(self.request("POST", f"/v1/maps/{_q(map_id)}/relocalize", body))

    def relocalize_image(
        self,
        map_id: str,
        image: bytes,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        *,
        distortion: Optional[Sequence[float]] = None,
        session: Optional[str] = None,
        timestamp: Optional[float] = None,
        frame_id: Optional[str] = None,
    ) -> Fix:
        """A PNG or JPEG; the server extracts the ORB features."""
        if image.startswith(b"\x89PNG\r\n\x1a\n"):
            content_type = "image/png"
        elif image.startswith(b"\xff\xd8\xff"):
            content_type = "image/jpeg"
        else:
            raise LifemapError("invalid_image", "the image is neither PNG nor JPEG")
        query: List[tuple] = [("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)]
        if distortion is not None:
            query += list(zip(("k1", "k2", "p1", "p2", "k3"), distortion))
        for name, value in (("timestamp", timestamp), ("frame_id", frame_id), ("session", session)):
            if value is not None:
                query.append((name, value))
        path = f"/v1/maps/{_q(map_id)}/relocalize?{urllib.parse.urlencode(query)}"
        j = self.request("POST", path, body=image, content_type=content_type)
        return Fix.from_json(j)

    # --- statistics, vocabulary, jobs, merges

    def stats(self, map_id: str) -> Dict[str, Any]:
        return self.request("GET", f"/v1/maps/{_q(map_id)}/stats")

    def job(self, job_id: str) -> Job:
        return Job.from_json(self.request("GET", f"/v1/jobs/{_q(job_id)}"))

    def wait_for_job(self, job_id: str, timeout: float = 600.0, poll: float = 0.1) -> Job:
        """Poll until the job is ``done`` (returned) or ``failed`` (``LifemapError`` with code
        ``job_failed``)."""
        deadline = time.monotonic() + timeout
        while True:
            job = self.job(job_id)
            if job.state == "done":
                return job
            if job.state == "failed":
                raise LifemapError("job_failed", json.dumps(job.report))
            if time.monotonic() > deadline:
                raise LifemapError("timeout", f"job {job_id} still {job.state} after {timeout} s")
            self._sleep(poll)

    def train_vocabulary(
        self, map_id: str, k: Optional[int] = None, levels: Optional[int] = None, wait: bool = True
    ) -> Union[str, Job]:
        """Start a vocabulary training; the finished job when ``wait``, else its id."""
        body = {name: v for name, v in (("k", k), ("levels", levels)) if v is not None}
        job = self.request("POST", f"/v1/maps/{_q(map_id)}/vocabulary/train", body)["job"]
        return self.wait_for_job(job) if wait else job

    def merge(
        self, map_id: str, sessions: Sequence[str], dry_run: bool = False, wait: bool = False
    ) -> Union[str, Job]:
        """Queue a merge (sent once, never retried); the finished job when ``wait``."""
        body = {"sessions": list(sessions), "dry_run": dry_run}
        job = self.request("POST", f"/v1/maps/{_q(map_id)}/merge", body)["job"]
        return self.wait_for_job(job) if wait else job


def batches(
    keyframes: Sequence[Mapping[str, Any]], points: Iterable[Mapping[str, Any]], size: int
) -> List[Tuple[List[Mapping[str, Any]], List[Mapping[str, Any]]]]:
    """Split keyframes into upload batches of ``size``, each with the points (``{"id",
    "position"}``) its keyframes' ``landmarks`` reference first."""
    size = max(1, size)
    by_id = {p["id"]: p for p in points}
    sent = set()
    out = []
    for start in range(0, len(keyframes), size):
        chunk = list(keyframes[start : start + size])
        pts = []
        for kf in chunk:
            for lid in kf.get("landmarks") or []:
                if lid is not None and lid not in sent:
                    sent.add(lid)
                    if lid in by_id:
                        pts.append(by_id[lid])
        out.append((chunk, pts))
    return out


def _q(segment: str) -> str:
    return urllib.parse.quote(str(segment), safe="")


def _answer_error(status: int, text: str, retry_after: Optional[str]) -> LifemapError:
    after: Optional[float] = None
    if retry_after is not None:
        try:
            after = float(retry_after)
        except ValueError:
            after = None
    try:
        err = json.loads(text)["error"]
        return LifemapError(str(err["code"]), str(err["message"]), status, after)
    except (ValueError, KeyError, TypeError):
        return LifemapError("unexpected", text[:2000], status, after)
