"""The dashboard's server over real sockets, without ROS: access, the controls, the stream."""

from __future__ import annotations

import http.client
import json
import select
import socket
import time

import pytest

from softgrip_ros.dashboard.board import Board
from softgrip_ros.dashboard.server import TOKEN_COOKIE, DashboardServer, access_token, is_loopback
from softgrip_ros.errors import SoftgripError

TOKEN = 'a-test-token-123'


class RecordingControls:
    """Controls that record what the page asked for."""

    controllers = ('grasp_force_controller', 'push_force_controller')

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def estop(self, engaged: bool) -> tuple[bool, str]:
        self.calls.append(('estop', engaged))
        return True, 'e-stop engaged' if engaged else 'released'

    def enable(self, controller: str, on: bool) -> tuple[bool, str]:
        self.calls.append(('enable', controller, on))
        return False, f'{controller}: no force sample yet'


@pytest.fixture
def served(request):
    """Serve on a free port; ``request.param``: (host, token)."""
    host, token = getattr(request, 'param', ('127.0.0.1', ''))
    board = Board(rate=50.0)
    controls = RecordingControls()
    server = DashboardServer(board, controls, host=host, port=0, token=token)
    server.start()
    yield server, board, controls
    server.close()


def call(server: DashboardServer, method: str, path: str, body: object = None,
         headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    connection = http.client.HTTPConnection('127.0.0.1', server.port, timeout=10)
    data = None if body is None else (body if isinstance(body, bytes)
                                      else json.dumps(body).encode())
    connection.request(method, path, body=data, headers=headers or {})
    response = connection.getresponse()
    result = response.status, dict(response.getheaders()), response.read()
    connection.close()
    return result


CONTROL = {'Content-Type': 'application/json', 'X-Softgrip-Request': '1'}


def test_on_loopback_the_page_and_its_files_are_served_without_a_token(served):
    server, _, _ = served
    status, headers, body = call(server, 'GET', '/')
    assert status == 200 and b'/static/dashboard.js' in body
    assert "script-src 'self'" in headers['Content-Security-Policy']
    for name in ('dashboard.js', 'dashboard.css'):
        status, headers, body = call(server, 'GET', f'/static/{name}')
        assert status == 200 and len(body) > 500
    # Nothing outside the shipped files, and no way out of the folder.
    assert call(server, 'GET', '/static/../server.py')[0] == 404
    assert call(server, 'GET', '/static/board.py')[0] == 404
    assert server.url == f'http://127.0.0.1:{server.port}/'


def test_the_page_and_its_script_fetch_nothing_from_elsewhere(served):
    server, _, _ = served
    for name in ('/', '/static/dashboard.js', '/static/dashboard.css'):
        text = call(server, 'GET', name)[2].decode()
        assert 'http://' not in text and 'https://' not in text and '//cdn' not in text, name


def test_on_loopback_a_foreign_host_name_is_refused(served):
    # A web site's own DNS name pointed at 127.0.0.1 (DNS rebinding) must not reach the page.
    server, _, _ = served
    status, _, body = call(server, 'GET', '/api/state', headers={'Host': 'evil.example:80'})
    assert status == 403 and b'not a loopback name' in body
    assert call(server, 'GET', '/api/state',
                headers={'Host': f'localhost:{server.port}'})[0] == 200
    assert server.refused == 1


@pytest.mark.parametrize('served', [('0.0.0.0', '')], indirect=True)
def test_off_loopback_every_request_without_the_token_is_refused(served):
    server, _, controls = served
    assert len(server.token) >= 20 and server.url.endswith(f'?token={server.token}')
    for method, path in (('GET', '/'), ('GET', '/static/dashboard.js'), ('GET', '/api/state'),
                         ('GET', '/api/stream'), ('POST', '/api/estop')):
        status, _, body = call(server, method, path, {'engaged': True}, CONTROL)
        assert status == 403 and body.startswith(b'refused: this dashboard needs its token')
    assert call(server, 'GET', '/?token=wrong-token-000')[0] == 403
    assert controls.calls == []
    # The token in the URL once: a cookie for the page's later requests, and a redirect that
    # takes the token out of the address bar.
    status, headers, _ = call(server, 'GET', f'/?token={server.token}')
    assert status == 303 and headers['Location'] == '/'
    cookie = headers['Set-Cookie'].split(';')[0]
    assert cookie == f'{TOKEN_COOKIE}={server.token}'
    assert 'SameSite=Strict' in headers['Set-Cookie'] and 'HttpOnly' in headers['Set-Cookie']
    assert call(server, 'GET', '/', headers={'Cookie': cookie})[0] == 200
    assert call(server, 'GET', '/api/state', headers={'Cookie': cookie})[0] == 200
    assert call(server, 'POST', '/api/estop', {'engaged': True},
                {**CONTROL, 'X-Softgrip-Token': server.token})[0] == 200
    assert controls.calls == [('estop', True)]


@pytest.mark.parametrize('served', [('127.0.0.1', TOKEN)], indirect=True)
def test_a_token_given_on_loopback_is_required_too(served):
    server, _, _ = served
    assert call(server, 'GET', '/api/state')[0] == 403
    assert call(server, 'GET', f'/api/state?token={TOKEN}')[0] == 200


def test_the_controls_reach_the_controls_object_and_answer_its_message(served):
    server, _, controls = served
    status, _, body = call(server, 'POST', '/api/estop', {'engaged': True}, CONTROL)
    assert status == 200 and json.loads(body) == {'ok': True, 'message': 'e-stop engaged'}
    status, _, body = call(server, 'POST', '/api/enable',
                           {'controller': 'push_force_controller', 'enable': True}, CONTROL)
    assert status == 200 and json.loads(body)['ok'] is False
    assert controls.calls == [('estop', True), ('enable', 'push_force_controller', True)]


@pytest.mark.parametrize('path, body, headers, status, says', [
    ('/api/estop', {'engaged': True}, {'Content-Type': 'application/json'}, 403,
     'X-Softgrip-Request'),   # what another site's form or simple fetch would send
    ('/api/estop', {'engaged': True}, {'X-Softgrip-Request': '1',
                                       'Content-Type': 'text/plain'}, 415, 'application/json'),
    ('/api/estop', {'engaged': 'yes'}, CONTROL, 400, 'engaged must be true or false'),
    ('/api/estop', b'{not json', CONTROL, 400, 'a JSON object'),
    ('/api/estop', [1, 2], CONTROL, 400, 'a JSON object'),
    ('/api/enable', {'controller': 'arm', 'enable': True}, CONTROL, 400, "no controller 'arm'"),
    ('/api/launch', {}, CONTROL, 404, 'no control'),
])
def test_a_bad_control_request_gets_one_line_and_moves_nothing(served, path, body, headers,
                                                               status, says):
    server, _, controls = served
    got, _, text = call(server, 'POST', path, body, headers)
    assert got == status and says in text.decode()
    assert b'\n' not in text.strip() and b'Traceback' not in text
    assert controls.calls == []


def test_an_oversized_control_body_is_refused(served):
    server, _, controls = served
    status, _, text = call(server, 'POST', '/api/estop', b'{"engaged": true}' + b' ' * 5000,
                           CONTROL)
    assert status == 400 and b'0-4096 bytes' in text and controls.calls == []


def test_the_stream_sends_init_then_frames_and_state_changes(served):
    server, board, _ = served
    board.update({'grasp.measured': 12.5})
    board.tick()
    connection = http.client.HTTPConnection('127.0.0.1', server.port, timeout=10)
    connection.request('GET', '/api/stream')
    response = connection.getresponse()
    assert response.status == 200
    assert response.getheader('Content-Type') == 'text/event-stream'

    def next_event() -> tuple[str, object]:
        name = None
        while True:
            line = response.fp.readline().decode().rstrip('\n')
            if line.startswith('event: '):
                name = line[7:]
            elif line.startswith('data: ') and name:
                return name, json.loads(line[6:])

    name, init = next_event()
    assert name == 'init' and init['frames'][-1][2] == 12.5
    assert init['layout']['controllers'] == list(RecordingControls.controllers)
    board.set_state('trial', 'short: recording at F1 = 2 N')
    board.update({'grasp.measured': 13.0})
    board.tick()
    seen: dict[str, list] = {}
    while 'state' not in seen or 'frames' not in seen:   # (a periodic resend may come first)
        name, payload = next_event()
        if name != 'state' or payload['trial']:
            seen[name] = payload
    assert seen['frames'][-1][0] == 2 and seen['frames'][-1][2] == 13.0
    assert seen['state']['trial'] == 'short: recording at F1 = 2 N'
    connection.close()


def test_streams_beyond_the_limit_are_told_so(served):
    server, _, _ = served
    server.streams = type(server.streams)(1)
    first = http.client.HTTPConnection('127.0.0.1', server.port, timeout=10)
    first.request('GET', '/api/stream')
    assert first.getresponse().status == 200
    status, _, body = call(server, 'GET', '/api/stream')
    assert status == 503 and body == b'too many dashboards open\n'
    first.close()


def test_a_port_in_use_is_one_line_error():
    holder = socket.socket()
    holder.bind(('127.0.0.1', 0))
    holder.listen()
    port = holder.getsockname()[1]
    with pytest.raises(SoftgripError, match=f'cannot serve the dashboard on 127.0.0.1:{port}'):
        DashboardServer(Board(), RecordingControls(), port=port)
    holder.close()


def test_the_api_refuses_what_a_browser_marks_as_sent_by_another_site(served):
    # Another site's page could otherwise hold every stream slot with 'no-cors' fetches.
    server, _, controls = served
    for path in ('/api/stream', '/api/state'):
        status, _, body = call(server, 'GET', path, headers={'Sec-Fetch-Site': 'cross-site'})
        assert status == 403 and b'serves its own page only' in body
    status, _, _ = call(server, 'POST', '/api/estop', {'engaged': False},
                        {**CONTROL, 'Sec-Fetch-Site': 'same-site'})
    assert status == 403 and controls.calls == []
    # A link to the page from elsewhere still opens it, and its own requests still work.
    assert call(server, 'GET', '/', headers={'Sec-Fetch-Site': 'cross-site'})[0] == 200
    assert call(server, 'GET', '/api/state', headers={'Sec-Fetch-Site': 'same-origin'})[0] == 200


def test_refusals_are_counted_each_and_logged_at_most_once_a_period():
    lines: list[str] = []
    server = DashboardServer(Board(), RecordingControls(), port=0, log=lines.append)
    server.start()
    try:
        for _ in range(5):
            call(server, 'GET', '/api/state', headers={'Host': 'evil.example'})
        assert server.refused == 5 and len(lines) == 1 and 'refused GET /api/state' in lines[0]
    finally:
        server.close()


def closed_by_the_server(connection: socket.socket, timeout: float = 10.0) -> bool:
    """Return whether the server ends the connection (EOF or a reset) within ``timeout``."""
    connection.settimeout(timeout)
    try:
        return connection.recv(100) == b''
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


def test_a_client_that_dribbles_its_request_is_dropped_at_the_deadline():
    # One byte every half second: each read is quick, and a per-read timeout never fires.
    server = DashboardServer(Board(), RecordingControls(), port=0)
    server.start()
    slow = socket.create_connection(('127.0.0.1', server.port))
    try:
        request = b'GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Pad: ' + b'a' * 64
        dropped = False
        for byte in request[:20]:   # ten seconds of it, were it let: past the 3 s deadline
            try:
                slow.sendall(bytes([byte]))
            except (BrokenPipeError, ConnectionResetError):
                dropped = True
                break
            if select.select([slow], [], [], 0.5)[0]:   # readable: the server's EOF
                dropped = closed_by_the_server(slow, 1.0)
                break
        assert dropped   # while it was still sending: a per-read timeout would wait for ever
        assert call(server, 'GET', '/api/state')[0] == 200
    finally:
        slow.close()
        server.close()


def test_slow_clients_cannot_keep_a_control_from_being_read():
    # Every slot held by clients that send nothing: a new connection takes the place of the
    # one that has been reading longest, and the e-stop is answered.
    server = DashboardServer(Board(), controls := RecordingControls(), port=0,
                             max_connections=4)
    server.start()
    idle = [socket.create_connection(('127.0.0.1', server.port)) for _ in range(4)]
    try:
        time.sleep(0.3)   # all four accepted, each holding a slot while it sends nothing
        status, _, body = call(server, 'POST', '/api/estop', {'engaged': True}, CONTROL)
        assert status == 200 and json.loads(body)['ok'] and controls.calls == [('estop', True)]
        assert closed_by_the_server(idle[0])   # the longest-waiting one made room
        assert server._http.dropped >= 1
    finally:
        for connection in idle:
            connection.close()
        server.close()


@pytest.mark.parametrize('body, message', [
    (b'[' * 2000 + b']' * 2000, 'nested deeper than'),
    (b'{"engaged": [[[[[true]]]]]}', 'nested deeper than'),
    (b'{"engaged": "[[[[[[[[[["}', 'engaged must be true or false'),
])
def test_deep_json_is_refused_in_one_line(served, capfd, body, message):
    server, _, controls = served
    status, _, answer = call(server, 'POST', '/api/estop', body, CONTROL)
    assert status == 400 and message in json.loads(answer)['message']
    assert controls.calls == [] and 'Traceback' not in capfd.readouterr().err


def test_a_control_from_another_origin_is_refused(served):
    server, _, controls = served
    host = f'127.0.0.1:{server.port}'
    status, _, _ = call(server, 'POST', '/api/estop', {'engaged': True},
                        {**CONTROL, 'Origin': 'http://evil.example'})
    assert status == 403 and controls.calls == []
    status, _, _ = call(server, 'POST', '/api/estop', {'engaged': True},
                        {**CONTROL, 'Origin': f'http://{host}'})
    assert status == 200 and controls.calls == [('estop', True)]


def test_an_empty_host_is_one_line_error():
    with pytest.raises(SoftgripError, match='the dashboard host is empty'):
        DashboardServer(Board(), RecordingControls(), host=' ', port=0)


def test_token_rules():
    assert is_loopback('127.0.0.1') and is_loopback('::1') and is_loopback('localhost')
    assert not is_loopback('0.0.0.0') and not is_loopback('192.168.1.5')
    assert not is_loopback('rig.local')
    assert access_token('127.0.0.1', '') == ''
    assert access_token('0.0.0.0', TOKEN) == TOKEN
    assert access_token('0.0.0.0', '') != access_token('0.0.0.0', '')
    for bad in ('short', 'has a space in it', 'semi;colon=cookie', 'percent%20sign', 'é' * 9):
        with pytest.raises(SoftgripError, match='8-128 characters'):
            access_token('0.0.0.0', bad)
