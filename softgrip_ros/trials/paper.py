"""`softgrip validate paper`: the paper's own measurements against our model, honestly.

Ma et al. give, in Table 3, the pixel coordinates of three cube vertices in a photograph for
F1 = 0..10 N at the section 4.1 set-up (20 mm fingertips, E = 1 MPa, grasp 30 N). From them:

- the image-plane turn of the face: the mean change in direction of its two visible edges,
  P1-P2 (left) and P2-P3 (bottom), in degrees;
- the image-plane translation of the face centre (the midpoint of the diagonal P1-P3), in mm,
  with the scale from the edge lengths (100 mm edge = the mean pixel length of P1-P2 and P2-P3).

The paper does not give its camera's axis or F1's exact point and direction. The stated
geometry here: the camera looks along the rig's z axis at the cube (a top view), so the image
turn is the model's thz and the image translation the model's (dx, dy); F1 is the rig file's.
Each is compared as a slope against F1 (least squares), uncalibrated and after fitting the
fingertip modulus scale to these two slopes, for the model of this rig (held fingertip, load
sharing) and for the paper's own model (equal contact loads, both fingertips grounded).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from softgrip_ros.model.rig import RigDescription, parse_rig
from softgrip_ros.trials.report import slope
from softgrip_ros.trials.stiffness_fit import predicted_displacements

#: Table 3 of the paper (Ma et al., Biomimetics 2023): F1 (N) -> pixel (x, y) of P1, P2, P3.
TABLE3 = {
    0: ((479, 233), (484, 669), (922, 663)), 1: ((479, 233), (485, 669), (923, 662)),
    2: ((479, 234), (487, 669), (924, 661)), 3: ((479, 234), (488, 670), (926, 660)),
    4: ((479, 235), (490, 670), (927, 659)), 5: ((479, 235), (491, 671), (929, 658)),
    6: ((479, 235), (493, 671), (931, 657)), 7: ((480, 236), (495, 671), (932, 655)),
    8: ((480, 236), (497, 672), (934, 654)), 9: ((480, 236), (499, 672), (936, 652)),
    10: ((480, 237), (500, 672), (938, 651)),
}
PAPER_CLAIMS = {'position_error_pct': 9.0, 'angle_error_pct': 5.58}
EDGE_MM = 100.0


def _angle(a: tuple[int, int], b: tuple[int, int]) -> float:
    return math.atan2(b[1] - a[1], b[0] - a[0])


def measurements() -> dict[str, Any]:
    """Return the paper's turn (deg) and centre translation (mm) per F1, from Table 3."""
    f1 = sorted(TABLE3)
    p1, p2, p3 = TABLE3[0]
    pixels = (math.dist(p1, p2) + math.dist(p2, p3)) / 2.0
    mm_per_px = EDGE_MM / pixels
    base = (_angle(p1, p2), _angle(p2, p3))
    centre0 = ((p1[0] + p3[0]) / 2.0, (p1[1] + p3[1]) / 2.0)
    turns, moves = [], []
    for f in f1:
        q1, q2, q3 = TABLE3[f]
        # Image y points down: a turn that is counter-clockwise on the page is negative here,
        # so the sign is flipped to the usual one (counter-clockwise positive).
        turn = -((_angle(q1, q2) - base[0]) + (_angle(q2, q3) - base[1])) / 2.0
        turns.append(math.degrees(turn))
        centre = ((q1[0] + q3[0]) / 2.0, (q1[1] + q3[1]) / 2.0)
        moves.append(((centre[0] - centre0[0]) * mm_per_px,
                      -(centre[1] - centre0[1]) * mm_per_px))
    return {'f1_n': [float(f) for f in f1], 'turn_deg': turns, 'translation_mm': moves,
            'mm_per_px': mm_per_px}


def model_response(rig: RigDescription, f1: list[float], scale: float = 1.0) -> dict[str, float]:
    """Return the model's turn (deg/N) about z and translation (mm/N) in x-y at this scale."""
    d = predicted_displacements(rig, f1, [rig.grasp_force] * len(f1), scale)
    x = np.array(f1)
    turn = slope(x, np.degrees(d[:, 5]))
    move = math.hypot(slope(x, d[:, 0] * 1e3), slope(x, d[:, 1] * 1e3))
    return {'turn_deg_per_n': turn, 'translation_mm_per_n': move}


def _errors(measured: dict[str, float], predicted: dict[str, float]) -> dict[str, float]:
    return {
        'angle_error_pct': abs(abs(measured['turn_deg_per_n']) - abs(predicted['turn_deg_per_n']))
        / abs(predicted['turn_deg_per_n']) * 100.0,
        'position_error_pct': abs(measured['translation_mm_per_n']
                                  - predicted['translation_mm_per_n'])
        / predicted['translation_mm_per_n'] * 100.0,
    }


def paper_variant(rig: RigDescription) -> RigDescription:
    """Return the rig under the paper's model: both fingertips grounded, equal loads."""
    raw = dict(rig.raw)
    raw['contact_model'] = {**raw['contact_model'], 'force_controlled': None,
                            'load_sharing': 'equal'}
    return parse_rig(raw, 'the paper model')


def validate(rig: RigDescription) -> dict[str, Any]:
    """Return the comparison (see the module docstring) as a JSON-able dict."""
    m = measurements()
    f1 = m['f1_n']
    x = np.array(f1)
    moves = np.array(m['translation_mm'])
    measured = {'turn_deg_per_n': slope(x, np.array(m['turn_deg'])),
                'translation_mm_per_n': math.hypot(slope(x, moves[:, 0]),
                                                   slope(x, moves[:, 1]))}
    rows = []
    for label, variant in (('this rig (held fingertip, load sharing)', rig),
                           ("the paper's model (grounded, equal loads)", paper_variant(rig))):
        plain = model_response(variant, f1)

        def cost(x: float, variant: RigDescription = variant) -> float:
            p = model_response(variant, f1, math.exp(x))
            return ((abs(p['turn_deg_per_n']) - abs(measured['turn_deg_per_n']))
                    / abs(measured['turn_deg_per_n'])) ** 2 + (
                (p['translation_mm_per_n'] - measured['translation_mm_per_n'])
                / measured['translation_mm_per_n']) ** 2
        fit = minimize_scalar(cost, bounds=(math.log(0.01), math.log(100.0)),
                              method='bounded', options={'xatol': 1e-6})
        scale = math.exp(float(fit.x))
        calibrated = model_response(variant, f1, scale)
        rows.append({'model': label, 'uncalibrated': {**plain, **_errors(measured, plain)},
                     'scale': scale,
                     'calibrated': {**calibrated, **_errors(measured, calibrated)}})
    return {'measured': measured, 'table3': m, 'models': rows, 'paper_claims': PAPER_CLAIMS,
            'geometry': 'camera along the rig z axis (top view): image turn = thz, image '
                        'translation = (dx, dy); F1 as in the rig file'}
