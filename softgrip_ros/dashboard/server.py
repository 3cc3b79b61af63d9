"""The dashboard's web server: the page, a live stream of frames and the two controls. No rclpy.

Standard library only (``http.server``), one thread per request. The page's own files ship in
``static/`` beside this module and nothing is fetched from elsewhere, so it works offline.

- ``GET /``: the page; ``GET /static/<file>``: its script and style.
- ``GET /api/stream``: Server-Sent Events. First ``init`` (the charts, the kept frames, the
  state), then ``frames`` as the board ticks and ``state`` when it changes; a comment line
  once a second otherwise, so a closed tab is noticed.
- ``GET /api/state``: the same as one JSON document (for scripts and tests).
- ``POST /api/estop`` ``{"engaged": true|false}`` and ``POST /api/enable``
  ``{"controller": name, "enable": true|false}``: the controls (:class:`Controls`).

Who may use it: the page moves motors, so by default it listens on 127.0.0.1 only. Bound to
any other address it needs a token (given, or generated and printed at start): in the URL's
``token`` query once (the server answers with a same-site cookie and a redirect that takes the
token out of the address bar) or an ``X-Softgrip-Token`` header; without it every request is
refused with 403. On loopback, a request whose ``Host`` is not a loopback name is refused too,
so another web site cannot reach the page through a DNS name of its own pointed at 127.0.0.1.
The API refuses requests a browser marks as sent by another site (``Sec-Fetch-Site``), and the
controls take only JSON with an ``X-Softgrip-Request`` header, which another site's page cannot
send without the CORS consent this server never gives; a browser's control request from
another origin (its ``Origin`` header) is refused too.

Slow clients cannot hold the e-stop off. A request (its line, headers and body) must arrive
within REQUEST_DEADLINE of the connection, or the connection is dropped: a client that sends
one byte every few seconds is not waited for. At most ``max_connections`` connections are read
at once, and a new one takes the place of the one that has been reading longest, so even a
crowd of slow clients cannot keep a control request from being read. Every connection carries
one request (``Connection: close``), and a control body's JSON is at most MAX_JSON_DEPTH deep.
"""

from __future__ import annotations

from collections.abc import Callable
import hmac
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
import io
import ipaddress
import json
import re
import secrets
import socket
import sys
import threading
import time
from typing import Any, Protocol
from urllib.parse import parse_qs, urlsplit

from softgrip_ros.dashboard.board import Board
from softgrip_ros.errors import SoftgripError

STATIC_TYPES = {'.html': 'text/html; charset=utf-8', '.js': 'text/javascript; charset=utf-8',
                '.css': 'text/css; charset=utf-8', '.svg': 'image/svg+xml'}
TOKEN_COOKIE = 'softgrip_token'
#: What a token may hold: safe in a URL, a cookie and a header without escaping.
TOKEN_CHARACTERS = re.compile(r'[A-Za-z0-9._~-]{8,128}')
REFUSAL_LOG_PERIOD = 5.0   # s: one log line per period at most, with the count since
MAX_BODY = 4096          # bytes: a control request is a few dozen
MAX_JSON_DEPTH = 4       # a control is one flat object
REQUEST_DEADLINE = 3.0   # s from the connection to the whole request (line, headers, body)
KEEPALIVE = 1.0          # s between comment lines on an idle stream
#: s between resends of an unchanged state: the page ages each diagnostic by its last receipt.
STATE_REFRESH = 1.0
SECURITY_HEADERS = {
    # Everything from this server only: no script, style or connection elsewhere.
    'Content-Security-Policy': ("default-src 'none'; script-src 'self'; style-src 'self'; "
                                "connect-src 'self'; img-src 'self' data:; "
                                "frame-ancestors 'none'; base-uri 'none'; form-action 'none'"),
    'X-Content-Type-Options': 'nosniff',
    'Referrer-Policy': 'no-referrer',   # the token may be in the URL
    'Cache-Control': 'no-store',
}


class Controls(Protocol):
    """What the page's buttons do (the node implements them over ROS)."""

    controllers: tuple[str, ...]

    def estop(self, engaged: bool) -> tuple[bool, str]:
        """Engage or release the e-stop; return success and a one-line message."""

    def enable(self, controller: str, on: bool) -> tuple[bool, str]:
        """Enable or disable one force controller; return success and a message."""


def is_loopback(host: str) -> bool:
    """Return whether ``host`` (an address or ``localhost``) is this machine only."""
    if host.strip('[]').lower() == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host.strip('[]')).is_loopback
    except ValueError:
        return False


def access_token(host: str, token: str) -> str:
    """Return the token the server will ask for: the given one, none on loopback, else new."""
    if token:
        if not TOKEN_CHARACTERS.fullmatch(token):
            raise SoftgripError('the dashboard token must be 8-128 characters of A-Z, a-z, '
                                '0-9 and ._~-')
        return token
    return '' if is_loopback(host) else secrets.token_urlsafe(18)


def static_files() -> dict[str, tuple[bytes, str]]:
    """Read the page's files from the installed package: name -> (content, type)."""
    folder = resources.files('softgrip_ros.dashboard') / 'static'
    files = {}
    for entry in folder.iterdir():
        suffix = '.' + entry.name.rsplit('.', 1)[-1]
        if entry.is_file() and suffix in STATIC_TYPES:
            files[entry.name] = (entry.read_bytes(), STATIC_TYPES[suffix])
    if 'index.html' not in files:
        raise SoftgripError(f'the dashboard page is missing from {folder}: reinstall softgrip_ros')
    return files


class DashboardServer:
    """Serves a :class:`Board` and :class:`Controls`; see the module docstring."""

    def __init__(self, board: Board, controls: Controls, host: str = '127.0.0.1',
                 port: int = 8080, token: str = '', max_streams: int = 8,
                 max_connections: int = 128,
                 log: Callable[[str], None] = lambda _line: None) -> None:
        if not host.strip():
            raise SoftgripError('the dashboard host is empty: give an address (127.0.0.1, '
                                '0.0.0.0, ::1, ...)')
        if max_connections < 1 or max_streams < 1:
            raise SoftgripError('the dashboard needs at least one connection and one stream')
        self.board = board
        self.controls = controls
        self.host = host
        self.token = access_token(host, token)
        self.loopback = is_loopback(host)
        self.log = log
        self.files = static_files()
        self.streams = threading.BoundedSemaphore(max_streams)
        self.stopping = threading.Event()
        self.refused = 0
        self._refusals_logged = (0, -REFUSAL_LOG_PERIOD)   # (count, monotonic time)
        handler = type('Handler', (_Handler,), {'dashboard': self})
        server_class = type('Server', (_LimitedServer,), {
            'address_family': socket.AF_INET6 if ':' in host else socket.AF_INET,
            'slots': max_connections})
        try:
            self._http = server_class((host.strip('[]'), port), handler)
        except OSError as exc:
            raise SoftgripError(f'cannot serve the dashboard on {host}:{port}: '
                                f'{exc.strerror or exc}') from None
        self.port = self._http.server_address[1]
        self._thread = threading.Thread(target=self._http.serve_forever, name='dashboard-http',
                                        kwargs={'poll_interval': 0.2}, daemon=True)

    @property
    def url(self) -> str:
        """Return the address to open, with the token when one is needed."""
        host = self.host if ':' not in self.host else f'[{self.host}]'
        if host in ('0.0.0.0', '[::]'):
            host = '127.0.0.1'   # what this machine's own browser can open
        return f'http://{host}:{self.port}/' + (f'?token={self.token}' if self.token else '')

    def start(self) -> None:
        """Serve in a thread of its own."""
        self._thread.start()

    def close(self) -> None:
        """End every stream, stop serving and release the port."""
        self.stopping.set()
        self.board.close()
        if self._thread.is_alive():
            self._http.shutdown()
            self._thread.join(timeout=5.0)
        self._http.server_close()

    def note_refusal(self, line: str) -> None:
        """Count a refused request; log it, at most once per period (with the count since)."""
        self.refused += 1
        count, last = self._refusals_logged
        now = time.monotonic()
        if now - last >= REFUSAL_LOG_PERIOD:
            since = self.refused - count
            self.log(line + (f' ({since - 1} more refused since the last line)'
                             if since > 1 else ''))
            self._refusals_logged = (self.refused, now)


class _LimitedServer(ThreadingHTTPServer):
    """A threading server that reads at most ``slots`` requests at once.

    When every slot is taken, the connection that has been reading longest is dropped for the
    new one: a crowd of slow clients (each of them dropped at its deadline anyway) cannot keep
    a quick request, an e-stop, from being read.
    """

    # Dropped and slow connections end in these; none is worth a traceback on stderr.
    QUIET_ERRORS = (BrokenPipeError, ConnectionResetError, ConnectionAbortedError, TimeoutError)
    slots: int
    daemon_threads = True

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._reading: dict[Any, float] = {}   # connection -> when it was accepted
        self._reading_lock = threading.Lock()
        self.dropped = 0
        super().__init__(*args, **kwargs)

    def process_request(self, request: Any, client_address: Any) -> None:
        """Start a thread for the connection, dropping the longest-reading one if need be."""
        with self._reading_lock:
            if len(self._reading) >= self.slots:
                oldest = min(self._reading, key=self._reading.__getitem__)
                del self._reading[oldest]
                self.dropped += 1
                try:
                    oldest.shutdown(socket.SHUT_RDWR)   # its thread's read ends, and so does it
                except OSError:
                    pass
            self._reading[request] = time.monotonic()
        try:
            super().process_request(request, client_address)
        except Exception:
            self.read(request)
            raise

    def handle_error(self, request: Any, client_address: Any) -> None:
        """Say nothing of a client that went away or was dropped; the rest as the base does."""
        if not isinstance(sys.exc_info()[1], self.QUIET_ERRORS):
            super().handle_error(request, client_address)

    def read(self, request: Any) -> None:
        """Free the slot of a connection whose request has been read (or that is ending)."""
        with self._reading_lock:
            self._reading.pop(request, None)

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        """Serve the connection, then make sure its slot is free."""
        try:
            super().process_request_thread(request, client_address)
        finally:
            self.read(request)


class _DeadlineReader(io.RawIOBase):
    """A socket's input that ends in TimeoutError at a deadline, however the bytes trickle.

    A socket timeout bounds one wait; a client sending a byte now and then never meets it.
    Each read here waits at most what is left until ``deadline`` (monotonic).
    """

    def __init__(self, connection: socket.socket, deadline: float) -> None:
        super().__init__()
        self._connection = connection
        self.deadline = deadline

    def readable(self) -> bool:
        """Return True: this is an input."""
        return True

    def readinto(self, buffer: Any) -> int:
        """Read what has come, waiting no later than the deadline."""
        left = self.deadline - time.monotonic()
        if left <= 0.0:
            raise TimeoutError('the request did not arrive in time')
        self._connection.settimeout(left)
        return self._connection.recv_into(buffer)


class _Handler(BaseHTTPRequestHandler):
    """One request; ``dashboard`` is set on the subclass the server makes."""

    dashboard: DashboardServer
    server_version = 'softgrip-dashboard'
    sys_version = ''
    protocol_version = 'HTTP/1.1'
    timeout = 10.0    # s: how long a write (a stream's frame) may wait for a slow reader

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the base's name
        """Keep rclpy's log free of one line per request; refusals are logged instead."""

    def setup(self) -> None:
        """Read the request through a deadline (REQUEST_DEADLINE from the connection)."""
        super().setup()
        self.rfile = io.BufferedReader(_DeadlineReader(self.connection, time.monotonic()
                                                       + REQUEST_DEADLINE))
        self.close_connection = True   # one request per connection

    def _request_read(self) -> None:
        # Its slot goes to the next connection, and writes get the ordinary timeout.
        self.server.read(self.request)
        self.connection.settimeout(self.timeout)

    # Access --------------------------------------------------------------------------------

    def _given_token(self, query: dict[str, list[str]]) -> str:
        if 'token' in query:
            return query['token'][0]
        if self.headers.get('X-Softgrip-Token'):
            return self.headers['X-Softgrip-Token']
        for part in self.headers.get('Cookie', '').split(';'):
            name, _, value = part.strip().partition('=')
            if name == TOKEN_COOKIE:
                return value
        return ''

    def _allowed(self, query: dict[str, list[str]], api: bool = True) -> bool:
        d = self.dashboard
        site = self.headers.get('Sec-Fetch-Site')
        if api and site not in (None, 'same-origin', 'none'):
            # Another site's page (a fetch, even 'no-cors'), not this page: refused before it
            # can hold a stream or reach a control.
            self._refuse(f'a {site} request: the dashboard API serves its own page only')
            return False
        if d.loopback:
            host = self.headers.get('Host', '')
            name = host.rsplit(':', 1)[0] if not host.endswith(']') else host
            if not is_loopback(name):
                self._refuse(f'Host {host!r} is not a loopback name: this dashboard is '
                             'for this machine only')
                return False
        if d.token and not hmac.compare_digest(self._given_token(query).encode(),
                                               d.token.encode()):
            self._refuse('this dashboard needs its token: open the address it printed at '
                         'start (…/?token=…)')
            return False
        return True

    def _refuse(self, reason: str) -> None:
        self.dashboard.note_refusal(f'refused {self.command} {self.path.split("?")[0]} from '
                                    f'{self.client_address[0]}: {reason}')
        self._send(HTTPStatus.FORBIDDEN, f'refused: {reason}\n'.encode(),
                   'text/plain; charset=utf-8')

    # Responses -----------------------------------------------------------------------------

    def _send(self, status: HTTPStatus, body: bytes, kind: str,
              extra: dict[str, str] | None = None) -> None:
        self._request_read()
        self.close_connection = True
        self.send_response(status)
        self.send_header('Connection', 'close')
        self.send_header('Content-Type', kind)
        self.send_header('Content-Length', str(len(body)))
        for name, value in {**SECURITY_HEADERS, **(extra or {})}.items():
            self.send_header(name, value)
        self.end_headers()
        if self.command != 'HEAD':
            self.wfile.write(body)

    def _json(self, status: HTTPStatus, payload: Any) -> None:
        self._send(status, json.dumps(payload, allow_nan=False).encode(), 'application/json')

    # Routes --------------------------------------------------------------------------------

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        """Serve the page, its files, the stream and the state."""
        parts = urlsplit(self.path)
        query = parse_qs(parts.query)
        path = parts.path
        if not self._allowed(query, api=path.startswith('/api/')):
            return
        d = self.dashboard
        if path in ('/', '/index.html'):
            if d.token and 'token' in query:
                # The page's own requests (script, stream, controls) then carry the token as
                # a cookie, and the address bar and history lose it. Strict: no other site's
                # request carries it.
                self._send(HTTPStatus.SEE_OTHER, b'', 'text/plain', {
                    'Location': '/', 'Set-Cookie': (f'{TOKEN_COOKIE}={d.token}; Path=/; '
                                                    'HttpOnly; SameSite=Strict')})
                return
            body, kind = d.files['index.html']
            self._send(HTTPStatus.OK, body, kind)
        elif path.startswith('/static/') and path[len('/static/'):] in d.files:
            body, kind = d.files[path[len('/static/'):]]
            self._send(HTTPStatus.OK, body, kind)
        elif path == '/api/state':
            version, state = d.board.state()
            frames = d.board.frames_after(0)
            self._json(HTTPStatus.OK, self._init(state, frames))
        elif path == '/api/stream':
            self._stream()
        elif path == '/favicon.ico':
            self._send(HTTPStatus.NO_CONTENT, b'', 'image/x-icon')
        else:
            self._send(HTTPStatus.NOT_FOUND, f'no page {path}\n'.encode(),
                       'text/plain; charset=utf-8')

    def _stream(self) -> None:
        d = self.dashboard
        if not d.streams.acquire(blocking=False):
            self._send(HTTPStatus.SERVICE_UNAVAILABLE, b'too many dashboards open\n',
                       'text/plain; charset=utf-8')
            return
        try:
            self._request_read()
            self.send_response(HTTPStatus.OK)
            self.send_header('Connection', 'close')
            self.send_header('Content-Type', 'text/event-stream')
            for name, value in SECURITY_HEADERS.items():
                self.send_header(name, value)
            self.end_headers()
            self.close_connection = True
            version, state = d.board.state()
            frames = d.board.frames_after(0)
            seq = frames[-1].seq if frames else 0
            self._event('init', self._init(state, frames))
            sent = time.monotonic()
            while not d.stopping.is_set() and not d.board.closed:
                due = time.monotonic() - sent > STATE_REFRESH
                frames, changed = d.board.wait(seq, -1 if due else version, KEEPALIVE)
                chunks = []
                if frames:
                    seq = frames[-1].seq
                    chunks.append(_event_text('frames', [f.as_json() for f in frames]))
                if changed is not None:
                    version, sent = changed[0], time.monotonic()
                    chunks.append(_event_text('state', changed[1]))
                self.wfile.write(''.join(chunks).encode() if chunks else b': idle\n\n')
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            pass  # the tab was closed: nothing to tell
        finally:
            d.streams.release()

    def _init(self, state: dict[str, Any], frames: list) -> dict[str, Any]:
        d = self.dashboard
        return {'layout': {**d.board.layout(), 'controllers': list(d.controls.controllers)},
                'state': state, 'frames': [f.as_json() for f in frames]}

    def _event(self, name: str, payload: Any) -> None:
        self.wfile.write(('retry: 1000\n' + _event_text(name, payload)).encode())
        self.wfile.flush()

    def do_POST(self) -> None:  # noqa: N802 - http.server's name
        """Run a control: the e-stop or a controller's enable."""
        parts = urlsplit(self.path)
        if not self._allowed(parse_qs(parts.query)):
            return
        if not self.headers.get('X-Softgrip-Request'):
            self._refuse('a control request needs the X-Softgrip-Request header (the page '
                         'sends it)')
            return
        origin = self.headers.get('Origin')
        if origin is not None and origin != f'http://{self.headers.get("Host", "")}':
            self._refuse(f'a control from another origin ({origin[:80]!r})')
            return
        request = self._body()
        if request is None:
            return
        # Read whole: its slot is free before the control runs (an enable can wait seconds),
        # so a crowd of new connections cannot drop it and lose its answer.
        self._request_read()
        d = self.dashboard
        try:
            if parts.path == '/api/estop':
                ok, message = d.controls.estop(_flag(request, 'engaged'))
            elif parts.path == '/api/enable':
                name = request.get('controller')
                if name not in d.controls.controllers:
                    raise ValueError(f'no controller {name!r} (one of '
                                     f'{", ".join(d.controls.controllers)})')
                ok, message = d.controls.enable(name, _flag(request, 'enable'))
            else:
                self._json(HTTPStatus.NOT_FOUND, {'ok': False, 'message': f'no control '
                                                  f'{parts.path}'})
                return
        except ValueError as exc:
            self._json(HTTPStatus.BAD_REQUEST, {'ok': False, 'message': str(exc)})
            return
        d.log(f'{parts.path[5:]} {json.dumps(request)} from {self.client_address[0]}: '
              f'{"ok" if ok else "refused"}: {message}')
        self._json(HTTPStatus.OK, {'ok': ok, 'message': message})

    def _body(self) -> dict[str, Any] | None:
        if self.headers.get('Content-Type', '').split(';')[0].strip() != 'application/json':
            self._json(HTTPStatus.UNSUPPORTED_MEDIA_TYPE,
                       {'ok': False, 'message': 'send the control as application/json'})
            return None
        try:
            length = int(self.headers.get('Content-Length', ''))
        except ValueError:
            length = -1
        if not 0 <= length <= MAX_BODY:
            self._json(HTTPStatus.BAD_REQUEST, {'ok': False, 'message':
                                                f'a control body is 0-{MAX_BODY} bytes'})
            self.close_connection = True
            return None
        data = self.rfile.read(length)
        if json_depth(data) > MAX_JSON_DEPTH:
            self._json(HTTPStatus.BAD_REQUEST, {'ok': False, 'message': 'the body is nested '
                                                f'deeper than {MAX_JSON_DEPTH}'})
            return None
        try:
            request = json.loads(data or b'null')
        except (ValueError, UnicodeDecodeError):
            request = None
        if not isinstance(request, dict):
            self._json(HTTPStatus.BAD_REQUEST, {'ok': False,
                                                'message': 'the body must be a JSON object'})
            return None
        return request


def json_depth(data: bytes) -> int:
    """Return how deep arrays and objects nest in JSON text (brackets inside strings aside).

    Counted before parsing: the parser recurses, and 2,000 nested brackets were a
    RecursionError in the request's thread.
    """
    depth = deepest = 0
    in_string = escaped = False
    for byte in data:
        if in_string:
            if escaped:
                escaped = False
            elif byte == 0x5C:      # backslash
                escaped = True
            elif byte == 0x22:      # closing quote
                in_string = False
        elif byte == 0x22:
            in_string = True
        elif byte in (0x5B, 0x7B):  # [ {
            depth += 1
            deepest = max(deepest, depth)
        elif byte in (0x5D, 0x7D):  # ] }
            depth -= 1
    return deepest


def _flag(request: dict[str, Any], key: str) -> bool:
    value = request.get(key)
    if not isinstance(value, bool):
        raise ValueError(f'{key} must be true or false, got {json.dumps(value)}')
    return value


def _event_text(name: str, payload: Any) -> str:
    text = json.dumps(payload, separators=(',', ':'), allow_nan=False)
    return f'event: {name}\ndata: {text}\n\n'
