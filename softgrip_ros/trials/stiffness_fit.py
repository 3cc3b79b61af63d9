"""Calibrate the fingertips' stiffness from recorded trials, and say how well it carries over.

The model's fingertip modulus E is scaled by one factor ``s`` (both fingertips, every
configuration alike): E_k -> s E_k. ``s`` is the least-squares fit, over every trial given, of
the model's slopes (displacement per newton of F1, computed at each hold's measured grasp
force and F1) to the measured ones, each component weighted by its uncalibrated predicted
slope, over the components the report compares (docs/TRIALS.md). The model is recomputed for
each trial value of ``s``: E enters through Hertz's contact radius as well as the springs, so
the displacements go roughly as s^(-2/3).

Cross-validation: ``s`` is fitted on each trial alone and the errors the report would show are
computed for each of the others, before and after.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar
import yaml

from softgrip_ros.errors import ConfigError, SoftgripError
from softgrip_ros.model.estimator import rig_with_overrides
from softgrip_ros.model.rig import RigDescription
from softgrip_ros.trials.report import (
    ELIGIBLE,
    StepValues,
    TrialData,
    configuration_rig,
    slope,
    steady_values,
)

SCALE_BOUNDS = (0.05, 20.0)


@dataclass(frozen=True)
class Group:
    """One configuration of one trial: its rig, steady steps, measured slopes, the weights."""

    trial: str
    rig: RigDescription
    steps: list[StepValues]
    measured: np.ndarray        # (6,) slopes per newton
    components: list[int]       # the compared components
    weights: np.ndarray         # 1 / |uncalibrated predicted slope| per component


def scaled_modulus(rig: RigDescription, scale: float) -> RigDescription:
    """Return the rig with every fingertip's Young's modulus multiplied by ``scale``."""
    overrides = {f'fingertips.{tip.name}.youngs_modulus':
                 tip.geometry.fingertip.youngs_modulus * scale for tip in rig.fingertips}
    return rig_with_overrides(rig, overrides, f'stiffness scale {scale:g}')


def predicted_displacements(rig: RigDescription, f1: list[float], grasp: list[float],
                            scale: float = 1.0) -> np.ndarray:
    """Return the model's displacement screws (k, 6) at each F1 and grasp force (N).

    Each contact is taken at its own load, as the rig's load sharing says.
    """
    model = scaled_modulus(rig, scale).grasp_model() if scale != 1.0 else rig.grasp_model()
    direction = rig.external_force.direction
    return np.array([model.stiffness(max(g, 1e-3), model.external_along(f * direction))
                     .displacement(rig.external_wrench(f)) for f, g in zip(f1, grasp)])


def model_slopes(rig: RigDescription, steps: list[StepValues], scale: float = 1.0) -> np.ndarray:
    """Return the model's displacement slopes against F1 at the steps' measured forces."""
    f1 = np.array([s.applied_f1_n for s in steps])
    predicted = predicted_displacements(rig, list(f1), [s.grasp_n for s in steps], scale)
    return np.array([slope(f1, predicted[:, i]) for i in range(6)])


def groups(trials: dict[str, TrialData]) -> list[Group]:
    """Return every configuration of every trial, ready to fit."""
    out = []
    for name, data in trials.items():
        steps = steady_values(data)
        for configuration in dict.fromkeys(s.configuration for s in steps):
            mine = [s for s in steps if s.configuration == configuration]
            if len(mine) < 2:
                continue
            rig = configuration_rig(data, configuration)
            f1 = np.array([s.applied_f1_n for s in mine])
            measured = np.array([slope(f1, np.array([s.measured[i] for s in mine]))
                                 for i in range(6)])
            predicted = model_slopes(rig, mine)
            components = []
            for indices in (range(0, 3), range(3, 6)):
                largest = max(abs(predicted[i]) for i in indices)
                components += [i for i in indices
                               if largest > 0.0 and abs(predicted[i]) >= ELIGIBLE * largest]
            weights = np.array([1.0 / abs(predicted[i]) for i in components])
            out.append(Group(name, rig, mine, measured, components, weights))
    if not out:
        raise ConfigError('no trial has a configuration with two or more completed steps: '
                          'nothing to fit')
    return out


def _cost(scale: float, fit: list[Group]) -> float:
    total = 0.0
    for g in fit:
        predicted = model_slopes(g.rig, g.steps, scale)
        residual = (g.measured[g.components] - predicted[g.components]) * g.weights
        total += float(residual @ residual)
    return total


def fit_scale(fit: list[Group]) -> float:
    """Return the modulus scale that best fits these groups (bounded, on a log scale)."""
    low, high = (math.log(b) for b in SCALE_BOUNDS)
    result = minimize_scalar(lambda x: _cost(math.exp(x), fit), bounds=(low, high),
                             method='bounded', options={'xatol': 1e-5})
    scale = math.exp(float(result.x))
    if not low + 1e-3 < result.x < high - 1e-3:
        raise SoftgripError(f'the fit ran into its bound (scale {scale:.3g}): the trials do not '
                            'look like the model at any fingertip stiffness')
    return scale


def errors_at(group: Group, scale: float) -> dict[str, float]:
    """Return the report's position and angle errors (%) for a group at a modulus scale."""
    predicted = model_slopes(group.rig, group.steps, scale)
    out = {}
    for name, indices in (('position_error_pct', range(0, 3)), ('angle_error_pct', range(3, 6))):
        values = [abs(group.measured[i] - predicted[i]) / abs(predicted[i]) * 100.0
                  for i in group.components if i in indices]
        out[name] = max(values) if values else math.nan
    return out


def calibrate(trials: dict[str, TrialData]) -> dict[str, Any]:
    """Fit the scale on all trials, and cross-validate: fit on each, test on the others."""
    every = groups(trials)
    scale = fit_scale(every)
    result: dict[str, Any] = {'scale': scale, 'trials': list(trials), 'cross_validation': [],
                              'fit_on_all': []}
    for g in every:
        result['fit_on_all'].append({'trial': g.trial, 'uncalibrated': errors_at(g, 1.0),
                                     'calibrated': errors_at(g, scale)})
    names = list(trials)
    if len(names) > 1:
        for name in names:
            own = [g for g in every if g.trial == name]
            if not own:
                continue
            alone = fit_scale(own)
            for g in every:
                if g.trial != name:
                    result['cross_validation'].append({
                        'fit_on': name, 'scale': alone, 'tested_on': g.trial,
                        'uncalibrated': errors_at(g, 1.0), 'calibrated': errors_at(g, alone)})
    return result


def calibrated_rig_text(rig: RigDescription, scale: float, sources: list[str]) -> str:
    """Return a rig file: ``rig`` with every fingertip's modulus multiplied by ``scale``."""
    raw = dict(rig.raw)
    raw['fingertips'] = [dict(t) for t in raw['fingertips']]
    for tip in raw['fingertips']:
        tip['youngs_modulus'] = float(tip['youngs_modulus']) * scale
    header = (f'# Calibrated by `softgrip calibrate`: fingertip moduli x {scale:.4f}, fitted to\n'
              + ''.join(f'#   {s}\n' for s in sources))
    return header + yaml.safe_dump(raw, sort_keys=False)
