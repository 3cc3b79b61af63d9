"""Benchmark of the dashboard's e-stop beside slow clients: its answer time, 64 of them or none.

The real dashboard node (`python -m softgrip_ros.nodes.dashboard`, rclpy, its e-stop published
on /softgrip/estop) serves on a free port. Its e-stop is POSTed as the page does, engaged and
released in turn, ROUNDS times, and each answer timed from the first byte sent to the last
received. Baseline, the same run: those rounds with nothing else connected. Then CLIENTS
slow clients each send a request one byte every DRIBBLE s, and start again when the server
drops them (as an attacker would); once they have held their connections for two of their
periods, the rounds are timed again. Goal: the slowest answer beside them within 1 s (the
issue's figure, an absolute one), and the ratio of the p99s reported.
"""

from __future__ import annotations

import http.client
import json
import socket
import subprocess
import sys
import threading
import time

import common
import numpy as np
from table import Row

CLIENTS = 64
DRIBBLE = 2.0        # s between a slow client's bytes
ROUNDS = 40
GOAL_S = 1.0
CONTROL = {'Content-Type': 'application/json', 'X-Softgrip-Request': '1'}


class SlowClient(threading.Thread):
    """Sends a request one byte every DRIBBLE s, for ever; reconnects when it is dropped."""

    def __init__(self, port: int, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.port, self.stop, self.drops = port, stop, 0

    def run(self) -> None:
        """Dribble, reconnecting whenever the server drops the connection, until stopped."""
        request = (b'POST /api/estop HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Pad: ' + b'a' * 4000)
        while not self.stop.is_set():
            try:
                with socket.create_connection(('127.0.0.1', self.port), timeout=5) as s:
                    for byte in request:
                        s.sendall(bytes([byte]))
                        if self.stop.wait(DRIBBLE):
                            return
            except OSError:
                self.drops += 1
                self.stop.wait(0.05)


def estop_rounds(port: int, rounds: int) -> list[float]:
    """Return the answer time (s) of each of ``rounds`` e-stop requests."""
    times = []
    for k in range(rounds):
        body = json.dumps({'engaged': k % 2 == 0}).encode()
        start = time.perf_counter()
        connection = http.client.HTTPConnection('127.0.0.1', port, timeout=30)
        connection.request('POST', '/api/estop', body=body, headers=CONTROL)
        response = connection.getresponse()
        response.read()
        times.append(time.perf_counter() - start)
        connection.close()
        if response.status != 200:
            raise RuntimeError(f'the e-stop was answered {response.status}')
        time.sleep(0.05)
    return times


def free_port() -> int:
    """Return a TCP port free on loopback now."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def run(rounds: int, clients: int) -> dict:
    """Measure both phases against one dashboard node; return their percentiles."""
    env = common.local_ros('95')
    port = free_port()
    node = subprocess.Popen([sys.executable, '-m', 'softgrip_ros.nodes.dashboard', '--ros-args',
                             '-p', f'port:={port}'], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    stop = threading.Event()
    try:
        if 'dashboard: open' not in (node.stdout.readline() if node.stdout else ''):
            raise RuntimeError('the dashboard node did not start')
        quiet = estop_rounds(port, rounds)
        crowd = [SlowClient(port, stop) for _ in range(clients)]
        for client in crowd:
            client.start()
        time.sleep(2 * DRIBBLE)
        loaded = estop_rounds(port, rounds)
        drops = sum(c.drops for c in crowd)
    finally:
        stop.set()
        node.terminate()
        node.wait(timeout=15)
    out = {'clients': clients, 'dribble_s': DRIBBLE, 'rounds': rounds,
           'slow_client_drops': drops}
    for name, times in (('quiet', quiet), ('slow_clients', loaded)):
        p50, p99 = np.percentile(times, [50, 99])
        out[name] = {'p50_s': float(p50), 'p99_s': float(p99), 'max_s': float(max(times))}
    out['meets_target'] = out['slow_clients']['max_s'] <= GOAL_S
    return out


def rows(r: dict) -> list[Row]:
    """Return the summary table's rows: the slowest e-stop answer beside the slow clients."""
    return [
        Row(24, f'dashboard e-stop answer beside {r["clients"]} slow clients, max of '
            f'{r["rounds"]}', 's', r['slow_clients']['max_s'], r['quiet']['max_s'],
            'no slow clients', ('<=', GOAL_S)),
        Row(24, f'dashboard e-stop answer beside {r["clients"]} slow clients, p99', 's',
            r['slow_clients']['p99_s'], r['quiet']['p99_s'], 'no slow clients'),
    ]


def main(argv: list[str] | None = None) -> int:
    """Run the slow-client benchmark and print its rows; write JSON when asked."""
    from table import text_table

    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--rounds', type=int, default=ROUNDS)
    parser.add_argument('--clients', type=int, default=CLIENTS)
    args = parser.parse_args(argv)
    r = run(args.rounds, args.clients)
    for name in ('quiet', 'slow_clients'):
        q = r[name]
        print(f'{name:<13} p50 {q["p50_s"] * 1e3:7.1f} ms  p99 {q["p99_s"] * 1e3:7.1f} ms  '
              f'max {q["max_s"] * 1e3:7.1f} ms')
    print(f'slow clients dropped by the server and reconnected: {r["slow_client_drops"]}')
    print(text_table(rows(r)))
    common.write_json(args.json, r)
    return 0


if __name__ == '__main__':
    sys.exit(main())
