"""Simultaneous stops: the whole suite, driving, SIGINT to every node at the same moment.

What a terminal multiplexer or a launch file does at Ctrl-C. Each round starts the fake suite
with the estimator, enables both force loops at the demo's setpoints, lets the traffic run,
then sends SIGINT to all seven processes in one loop and times each exit. Reported: the worst
exit time over every node and round, exit statuses other than 0, and teardown watchdog stacks
(``Timeout (0:00:12)!`` in a node's log: a teardown that hung). No baseline: the goal is the
issue's own (every node gone within 3 s, exit 0, no stack).
"""

from __future__ import annotations

from pathlib import Path
import signal
import sys
import tempfile
import time

import common

from softgrip_ros.trials.suite import FakeSuite

NODES = ('fake_rig', 'imu_driver', 'grasp_load_cell', 'push_load_cell',
         'grasp_force_controller', 'push_force_controller', 'stiffness_estimator')
TARGET_EXIT_S = 3.0
#: s a node may take before it counts as hung (then SIGKILL, so the next round can start).
GIVE_UP_S = 20.0


def _enable_both(executor, node, deadline: float) -> None:
    """Enable both loops at 10 N and 2 N (as the fault matrix drives them), until they run.

    Given once: after a second the push's setpoint_timeout takes it to 0 N, its loop running.
    """
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_srvs.srv import SetBool

    for name, setpoint in (('grasp_force_controller', 10.0), ('push_force_controller', 2.0)):
        parameters = node.create_client(SetParameters, f'/{name}/set_parameters')
        enable = node.create_client(SetBool, f'/{name}/enable')
        value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=setpoint)
        while time.monotonic() < deadline:
            if not (parameters.wait_for_service(timeout_sec=1.0)
                    and enable.wait_for_service(timeout_sec=1.0)):
                continue
            future = parameters.call_async(SetParameters.Request(
                parameters=[ParameterMsg(name='setpoint', value=value)]))
            executor.spin_until_future_complete(future, timeout_sec=2.0)
            future = enable.call_async(SetBool.Request(data=True))
            executor.spin_until_future_complete(future, timeout_sec=2.0)
            if future.done() and future.result().success:
                break
            time.sleep(0.5)   # no force sample yet: the load cell is still starting


def one_round(root: Path, index: int, executor, node) -> dict:
    """Start, drive, stop all at once; return each node's exit time (s) and status."""
    suite = FakeSuite(root / f'run{index}', root / f'logs{index}', nodes=NODES)
    suite.start()
    try:
        _enable_both(executor, node, time.monotonic() + 40.0)
        time.sleep(2.0)   # the loops driving, the estimator predicting
        processes = {name: entry.process for name, entry in suite.processes.items()}
        sent = time.monotonic()
        for process in processes.values():
            process.send_signal(signal.SIGINT)
        exits: dict[str, float] = {}
        codes: dict[str, int | None] = {}
        while len(exits) < len(processes) and time.monotonic() - sent < GIVE_UP_S:
            for name, process in processes.items():
                if name not in exits and process.poll() is not None:
                    exits[name] = time.monotonic() - sent
                    codes[name] = process.returncode
            time.sleep(0.005)
        for name, process in processes.items():
            if name not in exits:
                process.kill()
                process.wait()
                exits[name], codes[name] = GIVE_UP_S, None
    finally:
        suite.stop(timeout=5.0)
    stacks = [name for name in NODES
              if 'Timeout (0:00' in (root / f'logs{index}' / f'{name}.log').read_text(
                  errors='replace')]
    return {'exit_s': exits, 'codes': codes, 'stacks': stacks}


def run(rounds: int) -> dict:
    """Run ``rounds`` simultaneous stops; return every round's figures and the summary."""
    import rclpy
    import rclpy.executors

    common.local_ros('47')
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('stop_bench', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    results = []
    try:
        with tempfile.TemporaryDirectory(prefix='softgrip-stop-') as folder:
            for index in range(rounds):
                result = one_round(Path(folder), index, executor, node)
                results.append(result)
                worst = max(result['exit_s'].values())
                bad = {n: c for n, c in result['codes'].items() if c != 0}
                print(f'stop {index + 1}/{rounds}: slowest exit {worst:.2f} s'
                      + (f', exit status {bad}' if bad else '')
                      + (f', watchdog stacks {result["stacks"]}' if result['stacks'] else ''),
                      flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    times = sorted(t for r in results for t in r['exit_s'].values())
    return {'rounds': rounds, 'results': results,
            'worst_exit_s': times[-1] if times else None,
            'p50_exit_s': times[len(times) // 2] if times else None,
            'nonzero_exits': sum(c != 0 for r in results for c in r['codes'].values()),
            'stacks': sum(len(r['stacks']) for r in results),
            'rounds_all_within': sum(max(r['exit_s'].values()) <= TARGET_EXIT_S
                                     and all(c == 0 for c in r['codes'].values())
                                     and not r['stacks'] for r in results)}


def rows(r: dict) -> list:
    """Return this benchmark's table rows."""
    from table import Row

    n = r['rounds']
    return [
        Row(20, f'simultaneous SIGINT to the whole suite, slowest exit of {n} stops', 's',
            r['worst_exit_s'], None, '', ('<=', TARGET_EXIT_S)),
        Row(20, f'the same, stops with every node out in {TARGET_EXIT_S:g} s with status 0',
            'of stops', r['rounds_all_within'], None, '', ('>=', float(n))),
        Row(20, 'the same, teardown watchdog stacks', 'stacks', r['stacks'], None, '',
            ('<=', 0.0)),
    ]


def main(argv: list[str] | None = None) -> int:
    """Run the simultaneous-stop benchmark and print its rows; write JSON when asked."""
    from table import text_table

    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--rounds', type=int, default=20, help='stops (default 20)')
    args = parser.parse_args(argv)
    r = run(args.rounds)
    print(text_table(rows(r)))
    common.write_json(args.json, r)
    return 0


if __name__ == '__main__':
    sys.exit(main())
