"""The error every client call raises."""

from typing import Optional


class LifemapError(Exception):
    """A failed request.

    ``code`` is the server's error code (``not_found``, ``unauthorized``, ``invalid_frame_id``, ...)
    or one of the client's own: ``timeout`` (no answer in time), ``connect`` (the server could not
    be reached), ``decode`` (an answer that is not the expected JSON), ``unexpected`` (an error
    status without lifemap's error body), ``job_failed``. ``status`` is the HTTP status, or
    ``None`` when there was no answer; ``retry_after`` the seconds of a ``Retry-After`` header.
    """

    def __init__(
        self,
        code: str,
        message: str,
        status: Optional[int] = None,
        retry_after: Optional[float] = None,
    ):
        super().__init__(f"{code}: {message}" if status is None else f"HTTP {status}: {code}: {message}")
        self.code = code
        self.message = message
        self.status = status
        self.retry_after = retry_after
