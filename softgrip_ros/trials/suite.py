"""The node suite on the fake rig, as separate processes, without ROS launch.

The fake-rig preset of :class:`~softgrip_ros.bringup.processes.Suite`: the fake rig, the IMU
driver (serial, over the rig's ``imu`` pty), both load-cell readers, both force controllers
and, optionally, the stiffness estimator, as :func:`~softgrip_ros.bringup.description.fake_suite`
describes them, with their ports pointed into the run directory. Used by trials, tests and
benchmarks; each node's output goes to a log file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from softgrip_ros.bringup.description import FAKE_NODES, fake_suite
from softgrip_ros.bringup.processes import NodeProcess, Suite

__all__ = ['FakeSuite', 'NodeProcess']


def _typed(text: Any) -> Any:
    if not isinstance(text, str):
        return text
    value = yaml.safe_load(text) if text.strip() else ''
    return '' if value is None else value


@dataclass
class FakeSuite(Suite):
    """Starts and stops the suite on the fake rig; see the module docstring.

    ``nodes`` picks which of fake_rig, imu_driver, grasp_load_cell, push_load_cell,
    grasp_force_controller, push_force_controller and stiffness_estimator run;
    ``parameters`` sets more parameters per node (``{'fake_rig': {'seed': '3'}}``).
    """

    run_dir: Path
    log_dir: Path
    rig_file: Path | None = None
    #: The rig the estimator models, when it is not the one the fake rig simulates (a study of
    #: a model that is off, or a calibration test); None: the same file.
    model_rig_file: Path | None = None
    rig_name: str = 'fake_rig'
    nodes: tuple[str, ...] = FAKE_NODES
    parameters: dict[str, dict[str, str]] = field(default_factory=dict)
    #: Start the nodes in a session of their own, so that a terminal's Ctrl-C reaches only the
    #: caller (who stops the trial safely and then the suite), not every node at once.
    new_session: bool = False

    def __post_init__(self) -> None:
        # The values are what `-p name:=<text>` takes: read as YAML, as ROS would read them.
        typed = {node: {key: _typed(text) for key, text in values.items()}
                 for node, values in self.parameters.items()}
        specs = fake_suite(self.run_dir, rig_file=str(self.rig_file or ''),
                           model_rig_file=str(self.model_rig_file or ''),
                           rig_name=self.rig_name, nodes=self.nodes, parameters=typed)
        Suite.__init__(self, specs, self.log_dir, new_session=self.new_session,
                       ports_dir=Path(self.run_dir))
