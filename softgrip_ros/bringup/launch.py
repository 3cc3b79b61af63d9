"""What the launch files in launch/ compute: each node as launch_ros's ``Node`` takes it.

The launch files stay thin: they declare their arguments and turn each entry of
:func:`rig_launch_nodes` or :func:`fake_launch_nodes` into a ``launch_ros.actions.Node``.
Everything else is here, in the core, tested without launch (which has no wheel). The nodes
are those of the suite description (:mod:`softgrip_ros.bringup.description`), with the same
names, params files, parameters and remappings that ``softgrip up`` gives them.
"""

from __future__ import annotations

import os
from typing import Any

from softgrip_ros.bringup.description import (
    ESTIMATOR,
    FAKE_NODES,
    NodeSpec,
    discovery_refusal,
    fake_suite,
    on_side,
    rig_suite,
)
from softgrip_ros.bringup.rig_ports import load_rig_ports
from softgrip_ros.devices.ports import default_run_dir
from softgrip_ros.errors import ConfigError
from softgrip_ros.resources import PACKAGE, config_file

#: The launch arguments each file declares: name -> (default, description).
RIG_ARGUMENTS = {
    'ports': (None, 'the ports file naming each board (config/rig_ports.example.yaml)'),
    'namespace': ('', 'a namespace for every node and the topics they name (empty: none)'),
    'side': ('all', "all, or which computer of a split this is: rig (the boards' drivers and "
                    'the force path) or workstation (the estimator); docs/DEPLOYMENT.md'),
}
FAKE_ARGUMENTS = {
    'namespace': RIG_ARGUMENTS['namespace'],
    'side': RIG_ARGUMENTS['side'],
}


def node_arguments(spec: NodeSpec) -> dict[str, Any]:
    """Return the keyword arguments of ``launch_ros.actions.Node`` for one node."""
    parameters: list[Any] = []
    if spec.params_file:
        parameters.append(str(config_file(spec.params_file)))
    if spec.parameters:
        parameters.append(dict(spec.parameters))
    return {
        'package': PACKAGE,
        'executable': spec.executable,
        'name': spec.name,
        'namespace': spec.namespace,
        'parameters': parameters,
        'remappings': list(spec.remappings),
        'output': 'screen',
    }


def _side(side: str) -> str:
    if reason := discovery_refusal(side, os.environ):
        raise ConfigError(reason)
    return side


def rig_launch_nodes(ports_file: str, namespace: str = '',
                     side: str = 'all') -> list[dict[str, Any]]:
    """Return the nodes of rig.launch.py for a ports file, in start order, on ``side``."""
    if not ports_file.strip():
        raise ConfigError('rig.launch.py needs ports:=<your ports file> '
                          '(config/rig_ports.example.yaml is an example)')
    specs = rig_suite(load_rig_ports(ports_file), namespace=namespace)
    return [node_arguments(s) for s in on_side(specs, _side(side))]


def fake_launch_nodes(namespace: str = '', side: str = 'all') -> list[dict[str, Any]]:
    """Return the nodes of fake_rig.launch.py: the fake rig and the suite on it, on ``side``.

    The fake rig makes its ports in its default run directory, where the drivers look for
    them; a driver that starts first opens its port once it appears.
    """
    specs = fake_suite(default_run_dir(), namespace=namespace, nodes=(*FAKE_NODES, ESTIMATOR))
    return [node_arguments(s) for s in on_side(specs, _side(side))]
