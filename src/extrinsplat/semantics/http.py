"""The bounded HTTP transport of the VLM clients: retries, deadlines, size limits, no redirects.

:class:`HTTPTransport` posts a JSON request (or gets one URL) with ``requests`` and hands back a
response whose body is already read, or raises :class:`RequestFailed`:

- connect and read timeouts on every socket operation, and a deadline on the whole request (the
  two timeouts together, from its start), enforced while the status line and headers arrive as
  well as while the body does: a server that sends one byte now and then never holds a client;
- bounded retries with exponential backoff and jitter (:class:`RetryPolicy`) on connection
  errors, timeouts, 408, 429 and 5xx, honouring ``Retry-After`` (seconds or an HTTP date);
- redirects never followed (a POST would become a GET, and a key in a header would follow it to
  another host); other 4xx answers end the request at once;
- at most a stated number of body bytes.

The deadline is kept by a watchdog per request that shuts the connection's socket down when the
deadline passes, on the plain and TLS connections this module's sessions make (a SOCKS proxy's
connections have only the timeouts). API keys are checked by :func:`checked_key` and scrubbed,
by the caller's ``scrub``, from every text this module logs or raises.
"""

from __future__ import annotations

import codecs
import datetime
import email.utils
import json
import logging
import random
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import requests
from requests.adapters import HTTPAdapter
from urllib3.connection import HTTPConnection, HTTPSConnection
from urllib3.connectionpool import HTTPConnectionPool, HTTPSConnectionPool

log = logging.getLogger("extrinsplat.vlm")


class RequestFailed(RuntimeError):
    """A request that failed for good (after the retries, or at once when retrying cannot help).

    Parameters
    ----------
    message : str
        What happened (scrubbed of the key).
    status : int, optional
        The HTTP status; None when there was no answer.
    fatal : bool, optional
        True when every other request would fail the same way (bad key, wrong URL, a server
        that is not there).
    """

    def __init__(self, message: str, status: int | None = None, fatal: bool = False):
        super().__init__(message)
        self.status = status
        self.fatal = fatal


class BodyTooLong(Exception):
    """A response body longer than the bytes allowed."""


class NotUTF8Error(ValueError):
    """A response body that is not valid UTF-8.

    Attributes
    ----------
    offset : int
        The byte offset of the first invalid byte in the body.
    """

    def __init__(self, offset: int, data: bytes):
        super().__init__(f"not valid UTF-8 (byte {offset}: {data[offset : offset + 4]!r})")
        self.offset = offset


def retry_after_seconds(value: str | None, now: float | None = None) -> float | None:
    """Seconds to wait from a Retry-After header (delta-seconds or an HTTP date).

    Parameters
    ----------
    value : str or None
        The header's value.
    now : float, optional
        The current time, seconds since the epoch (default: time.time()).

    Returns
    -------
    float or None
        Seconds, >= 0; None when absent or unreadable. Dates without a zone are GMT.
    """
    if not value:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError, IndexError):
        return None
    if when is None:
        return None
    if when.tzinfo is None:  # asctime and "-0000" dates: HTTP dates are GMT, not local time
        when = when.replace(tzinfo=datetime.timezone.utc)
    return max(0.0, when.timestamp() - (time.time() if now is None else now))


def server_message(response: requests.Response, limit: int = 300) -> str:
    """The error text a server put in its answer, shortened (for messages only).

    Parameters
    ----------
    response : requests.Response
        The answer, its body read.
    limit : int, optional
        The most characters kept.

    Returns
    -------
    str
        ``{"error": {"message"}}`` (OpenAI, Gemini), ``{"error": "..."}`` (Ollama),
        ``{"message"}`` or ``{"detail"}``, else the body on one line.
    """
    try:
        body = response.json()
    except (ValueError, RecursionError):
        body = None
    if isinstance(body, dict):
        error = body.get("error")
        if isinstance(error, dict) and error.get("message"):
            text = str(error["message"])
            if error.get("status"):
                text += f" ({error['status']})"
            return text[:limit]
        for field in ("error", "message", "detail"):
            if isinstance(body.get(field), str) and body[field]:
                return body[field][:limit]
    text = (response.text or "").strip().replace("\n", " ")
    return text[:limit] + ("..." if len(text) > limit else "") if text else "(empty body)"


def status_hint(status: int) -> str:
    """What an HTTP error status most likely means for a VLM request.

    Parameters
    ----------
    status : int
        The HTTP status.

    Returns
    -------
    str
        A short hint.
    """
    if status == 401:
        return "the API key is missing or was refused"
    if status == 403:
        return "the API key has no access to this model or endpoint"
    if status == 404:
        return "unknown model or wrong base URL"
    if status == 413:
        return "request too large: send fewer or smaller key views"
    if status == 400:
        return "the server refused the request (check the model name, the API key and the image size)"
    return "the server refused the request"


def json_body(response: requests.Response) -> Any:
    """A response's body decoded as JSON, strictly UTF-8 (RFC 8259), a leading BOM allowed.

    Parameters
    ----------
    response : requests.Response
        The answer, its body read.

    Returns
    -------
    object
        The decoded JSON.

    Raises
    ------
    NotUTF8Error
        For a body that is not valid UTF-8 (never read with replacement characters).
    ValueError
        For a body that is not JSON.
    RecursionError
        For JSON nested too deeply.
    """
    data = response.content or b""
    skip = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    try:
        text = data[skip:].decode("utf-8")
    except UnicodeDecodeError as exc:
        raise NotUTF8Error(skip + exc.start, data) from None
    return json.loads(text)


def checked_key(key: str | None) -> str | None:
    """An API key without surrounding whitespace (a pasted newline).

    Parameters
    ----------
    key : str or None
        The key.

    Returns
    -------
    str or None
        The key; None for none or an empty one.

    Raises
    ------
    ValueError
        When it holds spaces or control characters inside (requests would put the whole header,
        key included, into its error); the message does not show the key.
    """
    if key is None:
        return None
    key = key.strip()
    if any(c.isspace() or ord(c) < 32 or ord(c) == 127 for c in key):
        raise ValueError(
            "the API key holds spaces or control characters; check how it was set (EXTRINSPLAT_VLM_API_KEY)"
        )
    return key or None


@dataclass(frozen=True)
class RetryPolicy:
    """Bounded retries with exponential backoff and jitter.

    The delay before retry i (0-based) is d = min(backoff_max_s, backoff_base_s * 2**i), drawn
    uniformly in [d/2, d] (jitter), or the server's Retry-After when that is longer.

    Attributes
    ----------
    max_retries : int
        At most this many more attempts after the first, >= 0.
    backoff_base_s, backoff_max_s : float
        Backoff base and cap, in seconds.
    max_retry_after_s : float
        A Retry-After above this, in seconds, ends the request with an error instead of waiting.

    Raises
    ------
    ValueError
        On construction, for a negative or non-integer value.
    """

    max_retries: int = 4
    backoff_base_s: float = 1.0
    backoff_max_s: float = 30.0
    max_retry_after_s: float = 120.0

    def __post_init__(self) -> None:
        if not (isinstance(self.max_retries, int) and self.max_retries >= 0):
            raise ValueError(f"max_retries must be an integer >= 0, got {self.max_retries!r}")
        for name in ("backoff_base_s", "backoff_max_s", "max_retry_after_s"):
            if not float(getattr(self, name)) >= 0.0:  # NaN fails too
                raise ValueError(f"{name} must be >= 0 seconds, got {getattr(self, name)!r}")

    def delay(self, attempt: int, retry_after_s: float | None, rng: random.Random) -> float:
        """The delay before a retry.

        Parameters
        ----------
        attempt : int
            The retry, 0-based.
        retry_after_s : float or None
            The server's Retry-After, in seconds.
        rng : random.Random
            The jitter's generator.

        Returns
        -------
        float
            Seconds to wait.
        """
        d = min(self.backoff_max_s, self.backoff_base_s * 2.0**attempt)
        d = d / 2.0 + rng.uniform(0.0, d / 2.0)
        return max(d, retry_after_s or 0.0)


RETRYABLE_EXCEPTIONS = (
    requests.ConnectionError,
    requests.Timeout,
    requests.exceptions.ChunkedEncodingError,
    requests.exceptions.ContentDecodingError,
)
"""The ``requests`` errors a retry may cure."""


# -- the deadline while the status line and headers arrive ------------------------------------------

_DEADLINE = threading.local()  # .at: the time.monotonic() by which this thread's request must end


class _DeadlineConnection:
    """A urllib3 connection whose request is cut when this thread's deadline passes.

    A watchdog timer, armed when the request is sent, shuts the socket down at the deadline; the
    blocked read then ends, and `getresponse` reports a timeout. Disarmed once the headers are in
    (the body is read against the same deadline by `read_body`).
    """

    _watchdog: threading.Timer | None = None
    _cut = False

    def request(self, *args: Any, **kwargs: Any) -> None:  # noqa: D102 - urllib3's
        self._disarm()
        at = getattr(_DEADLINE, "at", None)
        if at is not None:
            self._watchdog = threading.Timer(max(0.0, at - time.monotonic()), self._cut_now)
            self._watchdog.daemon = True
            self._watchdog.start()
        try:
            return super().request(*args, **kwargs)
        except BaseException:
            self._disarm()
            raise

    def getresponse(self, *args: Any, **kwargs: Any) -> Any:  # noqa: D102 - urllib3's
        try:
            return super().getresponse(*args, **kwargs)
        except Exception:
            if self._cut:  # a cut socket reads as a closed connection: it was the deadline
                raise TimeoutError("no complete status line and headers before the deadline") from None
            raise
        finally:
            self._disarm()

    def _cut_now(self) -> None:
        self._cut = True
        sock = self.sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:  # closed meanwhile
                pass

    def _disarm(self) -> None:
        if self._watchdog is not None:
            self._watchdog.cancel()
            self._watchdog = None
        self._cut = False


class _HTTPConnection(_DeadlineConnection, HTTPConnection):
    pass


class _HTTPSConnection(_DeadlineConnection, HTTPSConnection):
    pass


class DeadlineHTTPConnectionPool(HTTPConnectionPool):
    """urllib3's plain HTTP pool, its connections cut at the calling thread's deadline."""

    ConnectionCls = _HTTPConnection


class DeadlineHTTPSConnectionPool(HTTPSConnectionPool):
    """urllib3's TLS pool, its connections cut at the calling thread's deadline."""

    ConnectionCls = _HTTPSConnection


class _DeadlineAdapter(HTTPAdapter):
    """An HTTPAdapter whose pools (direct or through an HTTP proxy) make deadline connections."""

    _POOLS = {"http": DeadlineHTTPConnectionPool, "https": DeadlineHTTPSConnectionPool}

    def init_poolmanager(self, *args: Any, **kwargs: Any) -> None:  # noqa: D102 - requests'
        super().init_poolmanager(*args, **kwargs)
        self.poolmanager.pool_classes_by_scheme = dict(self._POOLS)

    def proxy_manager_for(self, proxy: str, **proxy_kwargs: Any) -> Any:  # noqa: D102 - requests'
        manager = super().proxy_manager_for(proxy, **proxy_kwargs)
        if not proxy.lower().startswith("socks"):
            manager.pool_classes_by_scheme = dict(self._POOLS)
        return manager


def deadline_session() -> requests.Session:
    """A requests session whose requests end at the deadline `HTTPTransport` sets.

    Returns
    -------
    requests.Session
        With `_DeadlineAdapter` mounted for http:// and https://.
    """
    session = requests.Session()
    session.mount("http://", _DeadlineAdapter())
    session.mount("https://", _DeadlineAdapter())
    return session


def read_body(response: requests.Response, deadline: float, max_bytes: int) -> None:
    """Read a streamed response's body into it, within a size and a time limit.

    Afterwards response.content and .json() work. The timeouts bound each read, not a server
    that trickles bytes, so the deadline is checked after every read.

    Parameters
    ----------
    response : requests.Response
        A response made with ``stream=True``.
    deadline : float
        The time.monotonic() by which the body must be in.
    max_bytes : int
        The most bytes the body may hold.

    Raises
    ------
    BodyTooLong
        Past `max_bytes` (the connection is closed).
    requests.ReadTimeout
        Past the deadline (the connection is closed).
    requests.RequestException
        As the reads raise them.
    """
    chunks, size = [], 0
    raw = response.raw
    # read1 returns what one socket read brings (iter_content would wait for 64 KiB, one
    # timeout per read): the deadline is checked after every read, however slowly bytes come
    reader = raw.read1 if hasattr(raw, "read1") else None
    pieces = iter(lambda: reader(1 << 16, decode_content=True), b"") if reader else response.iter_content(1 << 16)
    for chunk in pieces:
        chunks.append(chunk)
        size += len(chunk)
        if size > max_bytes:
            response.close()
            raise BodyTooLong(f"the answer is longer than {max_bytes / (1 << 20):g} MB; not a VLM answer")
        if time.monotonic() > deadline:
            response.close()
            raise requests.ReadTimeout("the answer took longer than the connect and read timeouts together")
    response._content = b"".join(chunks)


class HTTPTransport:
    """Requests to one server with timeouts, a deadline, bounded retries and a size limit.

    One session per thread, so one transport may serve a thread pool.

    Parameters
    ----------
    server : str
        The server's base URL, for the hints of the messages.
    timeout : tuple of float
        (connect, read) timeouts of each socket operation, in seconds; the deadline of a request
        is their sum, from its start.
    retry : RetryPolicy
        The retries.
    sleep : callable
        ``sleep(seconds)`` between retries.
    seed : int or None
        Seed of the jitter.
    label : str, optional
        Who asks, at the start of the log lines.
    scrub : callable, optional
        ``scrub(text)``: the text without secrets; applied to every log line and error message.
    """

    def __init__(
        self,
        server: str,
        timeout: tuple[float, float],
        retry: RetryPolicy,
        sleep: Callable[[float], None],
        seed: int | None,
        label: str = "HTTP",
        scrub: Callable[[str], str] = lambda text: text,
    ):
        self.server = server
        self.timeout = timeout
        self.retry = retry
        self.label = label
        self._scrub = scrub
        self._sleep = sleep
        self._rng = random.Random(seed)
        self._rng_lock = threading.Lock()
        self._local = threading.local()
        self._reached = False

    def session(self) -> requests.Session:
        """The session of the calling thread (a `deadline_session`)."""
        session = getattr(self._local, "session", None)
        if session is None:
            session = self._local.session = deadline_session()
        return session

    def get(self, url: str, headers: dict[str, str], timeout_s: float, max_bytes: int) -> requests.Response:
        """One GET, no retries, no redirects, ended within `timeout_s`.

        Parameters
        ----------
        url : str
            The URL.
        headers : dict of str to str
            The headers.
        timeout_s : float
            The most seconds it may take, connect and read together.
        max_bytes : int
            The most bytes the body may hold.

        Returns
        -------
        requests.Response
            Any status, the body read.

        Raises
        ------
        requests.RequestException, BodyTooLong
            No answer, or one past the limits.
        """
        timeout = (min(self.timeout[0], timeout_s), min(self.timeout[1], timeout_s))
        return self._send("GET", url, None, headers, timeout, time.monotonic() + timeout_s, max_bytes)

    def post(self, url: str, data: bytes, headers: dict[str, str], max_bytes: int) -> requests.Response:
        """POST with the retry policy; the successful (2xx) response, its body read.

        Parameters
        ----------
        url : str
            The URL.
        data : bytes
            The body.
        headers : dict of str to str
            The headers.
        max_bytes : int
            The most bytes an answer's body may hold.

        Returns
        -------
        requests.Response
            A 2xx response.

        Raises
        ------
        RequestFailed
            After the retries, or at once on a redirect, a 4xx that retrying cannot fix, a
            TLS failure, a body past `max_bytes` or a request that cannot be made.
        """
        attempts = self.retry.max_retries + 1
        for attempt in range(attempts):
            retry_after = None
            try:
                response = self._send(
                    "POST", url, data, headers, self.timeout, time.monotonic() + sum(self.timeout), max_bytes
                )
            except requests.exceptions.SSLError as exc:  # TLS to a plain-HTTP server, a bad certificate
                raise self._failed(
                    f"TLS failed ({exc}); check http:// or https:// in the base URL", fatal=True
                ) from None
            except RETRYABLE_EXCEPTIONS as exc:
                refused = isinstance(exc, requests.ConnectionError) and "refused" in str(exc).lower()
                if isinstance(exc, requests.ReadTimeout):
                    reason = "read timeout"
                else:
                    reason = "connection refused" if refused else f"no answer: {exc}"
                problem = f"{type(exc).__name__} ({reason})"
                status = None
            except BodyTooLong as exc:
                raise self._failed(str(exc), fatal=True) from None
            except requests.RequestException as exc:  # a bad header or URL: every request would fail so
                raise self._failed(f"the request could not be made ({type(exc).__name__}: {exc})", fatal=True) from None
            else:
                status = response.status_code
                self._reached = True
                if 200 <= status < 300:
                    return response
                if 300 <= status < 400:
                    raise self._failed(
                        f"HTTP {status}: the server redirects to {response.headers.get('Location')!r}; "
                        "give that URL as the base URL",
                        status,
                        fatal=True,
                    )
                message = server_message(response)
                if not (status in (408, 429) or status >= 500):
                    # Gemini answers a bad key with 400 INVALID_ARGUMENT "API key not valid"
                    fatal = status in (401, 403, 404) or (status == 400 and "api key" in message.lower())
                    raise self._failed(f"HTTP {status}, {status_hint(status)}: {message}", status, fatal)
                problem = f"HTTP {status}: {message}"
                retry_after = retry_after_seconds(response.headers.get("Retry-After"))
                response.close()
            if attempt == attempts - 1:
                break
            if retry_after is not None and retry_after > self.retry.max_retry_after_s:
                raise self._failed(
                    f"{problem}; the server asks to wait {retry_after:.0f} s, more than "
                    f"max_retry_after_s={self.retry.max_retry_after_s:g}",
                    status,
                )
            with self._rng_lock:
                delay = self.retry.delay(attempt, retry_after, self._rng)
            log.warning(self._scrub(f"{self.label}: {problem}; retry {attempt + 1}/{attempts - 1} in {delay:.2f} s"))
            self._sleep(delay)
        # a server that never answered this transport and refuses connections is not there: every
        # other request would fail alike (a build stops at once instead of retrying each object)
        never_reached = status is None and "connection refused" in problem and not self._reached
        hint = f"; is the server running at {self.server}?" if never_reached else ""
        raise self._failed(f"gave up after {attempts} attempts; last: {problem}{hint}", status, fatal=never_reached)

    def _send(
        self,
        method: str,
        url: str,
        data: bytes | None,
        headers: dict[str, str],
        timeout: tuple[float, float],
        deadline: float,
        max_bytes: int,
    ) -> requests.Response:
        """One request, the deadline kept from the request's start to its body's end."""
        _DEADLINE.at = deadline
        try:
            # no redirects: a POST would turn into a GET, and a header key follow to the new host
            response = self.session().request(
                method, url, data=data, headers=headers, timeout=timeout, allow_redirects=False, stream=True
            )
        finally:
            _DEADLINE.at = None
        read_body(response, deadline, max_bytes)
        return response

    def _failed(self, message: str, status: int | None = None, fatal: bool = False) -> RequestFailed:
        return RequestFailed(self._scrub(message), status, fatal)
