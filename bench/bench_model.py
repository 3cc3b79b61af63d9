"""Benchmark of the stiffness model's hot paths, as ratios against a plain Python baseline.

Two operations, each timed call by call and reported as p50/p90/p99:

* update: one estimator step on a built K_G: the forward displacement screw for the measured
  F1, and the inverse (F1's magnitude from the rotation it caused);
* rebuild: K_G for a new grasp force (Hertz per contact, closed form, factorisation).

Baselines, each doing the same job:

* per-spring: K_G assembled spring by spring in Python loops (line vectors in the object
  frame, outer products summed by hand), then numpy's solve; for the update on every step,
  which is what a straightforward estimator without a kept model would do;
* numpy-solve (update only): K_G already built, and each step solves it with numpy for the
  displacement and for F1's rotation per newton: the fair comparison for the update itself.

Everything runs interleaved in one process, so machine noise falls on all; the ratios are the
result, the absolute numbers are for the issue's targets (update <= 20 us, rebuild <= 200 us at
p99).
"""

from __future__ import annotations

from collections.abc import Callable
import gc
import math
import sys
import time

import common
import numpy as np
from table import Row

from softgrip_ros.model.rig import RigDescription, load_rig
from softgrip_ros.resources import config_file

TARGET_US = {'update': 20.0, 'rebuild': 200.0}


def baseline_grasp_stiffness(rig: RigDescription, grasp_force: float) -> list[list[float]]:
    """K_G the plain way: every spring of every contact, in Python loops.

    With a force-controlled fingertip, its normal translation is condensed out by hand too
    (k - c c^T / (n . c), c = k_held n), as the model does.
    """
    k = [[0.0] * 6 for _ in range(6)]
    m, n = rig.m, rig.n
    held = [[0.0] * 6 for _ in range(6)]
    normal = [0.0] * 6
    for tip in rig.fingertips:
        is_held = tip.name == rig.force_controlled
        if is_held:
            normal[:3] = [tip.frame.rotation.tolist()[r][2] for r in range(3)]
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
                            if is_held:
                                held[r][c] += w * line[r] * line[c]
    if rig.force_controlled is not None:
        column = [sum(held[r][c] * normal[c] for c in range(6)) for r in range(6)]
        along = sum(normal[r] * column[r] for r in range(6))
        for r in range(6):
            for c in range(6):
                k[r][c] -= column[r] * column[c] / along
    return k


def timed(fn: Callable[[], object], count: int) -> list[float]:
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

    unit_wrench = np.concatenate([direction, np.cross(rig.external_force.point, direction)])

    def solve_update(k):
        d = np.linalg.solve(k, wrench)
        unit = np.linalg.solve(k, unit_wrench)[3:]
        return float(unit @ d[3:]) / float(unit @ unit)

    def baseline_update():
        solve_update(np.array(baseline_grasp_stiffness(rig, rig.grasp_force)))

    built = stiffness.matrix.copy()

    def numpy_update():
        solve_update(built)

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

    jobs = {
        'update': (ours_update, {'per-spring': baseline_update, 'numpy-solve': numpy_update}),
        'rebuild': (ours_rebuild, {'per-spring': baseline_rebuild}),
    }
    samples = {name: ([], {b: [] for b in baselines}) for name, (_, baselines) in jobs.items()}
    for ours, baselines in jobs.values():
        for fn in (ours, *baselines.values()):
            timed(fn, 200)  # warm caches and numpy's dispatch
    gc.disable()  # collections would land on whichever call is unlucky
    try:
        for _ in range(rounds):
            for name, (ours, baselines) in jobs.items():
                samples[name][0].extend(timed(ours, per_round))
                for label, fn in baselines.items():
                    samples[name][1][label].extend(timed(fn, max(per_round // 10, 1)))
    finally:
        gc.enable()
    results = {}
    for name, (ours, baselines) in samples.items():
        o = percentiles(ours)
        results[name] = {
            'ours_us': o, 'target_p99_us': TARGET_US[name],
            'meets_target': o['p99'] <= TARGET_US[name],
            'baselines': {label: {'us': (b := percentiles(values)),
                                  'speedup_p50': b['p50'] / o['p50'],
                                  'speedup_p99': b['p99'] / o['p99']}
                          for label, values in baselines.items()},
        }
    return results


def rows(r: dict) -> list[Row]:
    """Return the summary table's rows: update and rebuild p99 against their fair baselines."""
    update, rebuild = r['update'], r['rebuild']
    return [Row(3, 'model update (forward + inverse), p99', 'us', update['ours_us']['p99'],
                update['baselines']['numpy-solve']['us']['p99'], 'numpy solve',
                ('<=', TARGET_US['update'])),
            Row(3, 'K_G rebuild for a new grasp force, p99', 'us', rebuild['ours_us']['p99'],
                rebuild['baselines']['per-spring']['us']['p99'], 'per-spring loops',
                ('<=', TARGET_US['rebuild']))]


def main(argv: list[str] | None = None) -> int:
    """Run the model benchmark and print its table; write JSON when asked."""
    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--rounds', type=int, default=20)
    parser.add_argument('--per-round', type=int, default=1000)
    args = parser.parse_args(argv)
    results = run(args.rounds, args.per_round)
    print('model: ours against plain baselines (same run, interleaved)')
    print(f'{"operation":<9} {"ours p50/p90/p99 us":>24} {"target p99":>11} {"met":>4}   '
          f'{"baseline":<12} {"p50/p99 us":>17} {"speed-up p50/p99":>17}')
    for name, r in results.items():
        o = r['ours_us']
        head = (f'{name:<9} {o["p50"]:7.1f} {o["p90"]:7.1f} {o["p99"]:8.1f} '
                f'{r["target_p99_us"]:8.0f} us {common.verdict(r["meets_target"]):>4}   ')
        for label, b in r['baselines'].items():
            print(f'{head}{label:<12} {b["us"]["p50"]:8.1f} {b["us"]["p99"]:8.1f} '
                  f'{b["speedup_p50"]:8.1f}x {b["speedup_p99"]:6.1f}x')
            head = ' ' * len(head)
    common.write_json(args.json, results)
    return 0


if __name__ == '__main__':
    sys.exit(main())
