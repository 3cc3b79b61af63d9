"""`make bench`: every benchmark in bench/, results also written to bench/results/."""

from __future__ import annotations

from pathlib import Path
import sys

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_dashboard  # noqa: E402
import bench_estimator  # noqa: E402
import bench_fake_rig  # noqa: E402
import bench_force_controller  # noqa: E402
import bench_imu  # noqa: E402
import bench_load_cell  # noqa: E402
import bench_model  # noqa: E402
import bench_protocol  # noqa: E402


def main() -> int:
    """Run each benchmark in turn."""
    results = HERE / 'results'
    status = bench_model.main(['--json', str(results / 'model.json')])
    print()
    status = status or bench_protocol.main(['--json', str(results / 'protocol.json')])
    print()
    status = status or bench_fake_rig.main(['--json', str(results / 'fake_rig.json')])
    print()
    status = status or bench_imu.main(['--json', str(results / 'imu.json')])
    print()
    status = status or bench_load_cell.main(['--json', str(results / 'load_cell.json')])
    print()
    status = status or bench_force_controller.main(
        ['--json', str(results / 'force_controller.json')])
    print()
    status = status or bench_estimator.main(['--json', str(results / 'estimator.json')])
    print()
    return status or bench_dashboard.main(['--json', str(results / 'dashboard.json')])


if __name__ == '__main__':
    sys.exit(main())
