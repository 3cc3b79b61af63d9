"""Benchmark of the stiffness model's hot paths, as ratios against a plain Python baseline.

Two operations, each timed call by call and reported as p50/p90/p99:

* update: one estimator step on a built K_G: the forward displacement screw for the measured
  F1, and the inverse (F1's magnitude from the rotation it caused);
* rebuild: K_G for a new grasp force (Hertz per contact, closed form, factorisation).

The baseline does the same job the plain way: K_G assembled spring by spring in Python loops
(line vectors in the object frame, outer products summed by hand), then numpy's solve; for the
update it does so on every step, since without the factorised model there is nothing to keep.
Both run interleaved in one process, so machine noise falls on both; the ratio is the result,
the absolute numbers are for the issue's targets (update <= 20 us, rebuild <= 200 us at p99).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
from pathlib import Path
import sys
import time

import numpy as np

from softgrip_ros.model.rig import RigDescription, load_rig
from softgrip_ros.resources import config_file

TARGET_US = {'update': 20.0, 'rebuild': 200.0}


def baseline_grasp_stiffness(rig: RigDescription, grasp_force: float) -> list[list[float]]:
    """K_G the plain way: every spring of every contact, in Python loops."""
    k = [[0.0] * 6 for _ in range(6)]
    m, n = rig.m, rig.n
    for tip in rig.fingertips:
        hertz = tip.geometry.at_force(grasp_force)
        radius = hertz.contact_radius
        stiffness = (hertz.tangential_stiffness, hertz.tangential_stiffness,
                     hertz.normal_stiffness)
        rot = tip.frame.rotation.tolist()
        pos = tip.frame.position.tolist()
        for j in range(1, n + 1):
            a = math.sqrt(j / n) * radius
            for i in range(1, m + 1):
                phi = i * 2.0 * math.pi / m
                local = (a * math.cos(phi), a * math.sin(phi), 0.0)
                p = [pos[r] + sum(rot[r][c] * local[c] for c in range(3)) for r in range(3)]
                for axis in range(3):
                    s = [rot[r][axis] for r in range(3)]
                    line = s + [p[1] * s[2] - p[2] * s[1], p[2] * s[0] - p[0] * s[2],
                                p[0] * s[1] - p[1] * s[0]]
                    w = stiffness[axis] / (m * n)
                    for r in range(6):
                        for c in range(6):
                            k[r][c] += w * line[r] * line[c]
    return k


def timed(fn, count: int) -> list[float]:
    """Return the duration of each of ``count`` calls, in microseconds."""
    samples = []
    for _ in range(count):
        start = time.perf_counter_ns()
        fn()
        samples.append((time.perf_counter_ns() - start) / 1000.0)
    return samples


def percentiles(samples: list[float]) -> dict[str, float]:
    """Return p50, p90 and p99 of the samples."""
    p50, p90, p99 = np.percentile(samples, [50, 90, 99])
    return {'p50': float(p50), 'p90': float(p90), 'p99': float(p99)}


def run(rounds: int, per_round: int) -> dict[str, dict]:
    """Time both operations, ours and baseline interleaved, and return their statistics."""
    rig = load_rig(config_file('rig.yaml'))
    model = rig.grasp_model()
    stiffness = model.stiffness(rig.grasp_force)
    inverter = stiffness.inverter(rig.external_force.point, rig.external_force.direction)
    wrench = rig.external_wrench(5.0)
    direction = rig.external_force.direction

    def ours_update():
        d = stiffness.displacement(wrench)
        inverter.solve(d[3:])

    def baseline_update():
        k = np.array(baseline_grasp_stiffness(rig, rig.grasp_force))
        d = np.linalg.solve(k, wrench)
        unit = np.linalg.solve(k, np.concatenate(
            [direction, np.cross(rig.external_force.point, direction)]))[3:]
        float(unit @ d[3:]) / float(unit @ unit)

    grasp_forces = np.linspace(10.0, 50.0, 97)
    state = {'i': 0}

    def next_force() -> float:
        state['i'] = (state['i'] + 1) % len(grasp_forces)
        return float(grasp_forces[state['i']])

    def ours_rebuild():
        model.stiffness(next_force())

    def baseline_rebuild():
        np.linalg.inv(np.array(baseline_grasp_stiffness(rig, next_force())))

    # Agreement first: a fast wrong answer is no result.
    reference = np.linalg.solve(np.array(baseline_grasp_stiffness(rig, rig.grasp_force)), wrench)
    assert np.allclose(stiffness.displacement(wrench), reference, rtol=1e-9, atol=1e-15)

    jobs = {'update': (ours_update, baseline_update), 'rebuild': (ours_rebuild, baseline_rebuild)}
    samples = {name: ([], []) for name in jobs}
    for fn_pair in jobs.values():
        for fn in fn_pair:
            timed(fn, 200)  # warm caches and numpy's dispatch
    gc.disable()  # collections would land on whichever call is unlucky
    try:
        for _ in range(rounds):
            for name, (ours, baseline) in jobs.items():
                samples[name][0].extend(timed(ours, per_round))
                samples[name][1].extend(timed(baseline, max(per_round // 10, 1)))
    finally:
        gc.enable()
    results = {}
    for name, (ours, baseline) in samples.items():
        o, b = percentiles(ours), percentiles(baseline)
        results[name] = {
            'ours_us': o, 'baseline_us': b,
            'speedup_p50': b['p50'] / o['p50'], 'speedup_p99': b['p99'] / o['p99'],
            'target_p99_us': TARGET_US[name], 'meets_target': o['p99'] <= TARGET_US[name],
            'samples': [len(ours), len(baseline)],
        }
    return results


def main(argv: list[str] | None = None) -> int:
    """Run the model benchmark and print its table; write JSON when asked."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rounds', type=int, default=20)
    parser.add_argument('--per-round', type=int, default=1000)
    parser.add_argument('--json', type=Path, help='also write the results here')
    args = parser.parse_args(argv)
    results = run(args.rounds, args.per_round)
    print('model: ours vs plain per-spring Python loop (same run, interleaved)')
    print(f'{"operation":<9} {"ours p50/p90/p99 us":>24} {"baseline p50/p99 us":>22} '
          f'{"speed-up p50/p99":>17} {"target p99":>11} {"met":>4}')
    for name, r in results.items():
        o, b = r['ours_us'], r['baseline_us']
        print(f'{name:<9} {o["p50"]:7.1f} {o["p90"]:7.1f} {o["p99"]:8.1f} '
              f'{b["p50"]:10.1f} {b["p99"]:10.1f} {r["speedup_p50"]:8.1f}x '
              f'{r["speedup_p99"]:6.1f}x {r["target_p99_us"]:8.0f} us '
              f'{"yes" if r["meets_target"] else "NO":>4}')
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
