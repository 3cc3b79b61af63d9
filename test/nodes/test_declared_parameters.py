"""What each node declares while it runs is what its PARAMETERS spec (and so its doc) lists.

The docs test holds each doc's table to the spec; this holds the running node to it, so a
parameter declared outside the spec cannot go undocumented.
"""

from __future__ import annotations

import importlib

from rclpy.parameter import Parameter

from softgrip_ros.nodes import PARAMETER_DOCS

#: rclpy's own, on every node.
RCLPY_OWN = {'use_sim_time', 'start_type_description_service'}
#: How each node is built here without its devices: the class, and overrides that keep it
#: off real hardware and shared ports.
BUILT = {
    'imu_driver': ('ImuDriverNode', {'transport': 'sim'}),
    'load_cell': ('LoadCellNode', {'port': 'TMP/none'}),
    'force_controller': ('ForceControllerNode', {'motor_port': 'TMP/none'}),
    'stiffness_estimator': ('StiffnessEstimatorNode', {}),
    'fake_rig': ('FakeRigNode', {'run_dir': 'TMP/rig'}),
    'dashboard': ('DashboardNode', {'port': 0}),
}


def test_every_node_declares_exactly_its_spec(ros, tmp_path):
    # The recorder's executable declares its two on a throwaway node from the same spec.
    assert set(BUILT) | {'recorder'} == set(PARAMETER_DOCS)
    for name, (cls_name, overrides) in BUILT.items():
        module = importlib.import_module(f'softgrip_ros.nodes.{name}')
        values = {k: v.replace('TMP', str(tmp_path)) if isinstance(v, str) else v
                  for k, v in overrides.items()}
        node = getattr(module, cls_name)(context=ros, parameter_overrides=[
            Parameter(k, value=v) for k, v in values.items()])
        try:
            declared = set(node._parameters) - RCLPY_OWN
        finally:
            node.destroy_node()
        spec = module.PARAMETERS
        undeclared = [p.name for p in spec
                      if not p.is_template and p.name not in declared]
        unlisted = sorted(n for n in declared if not any(p.matches(n) for p in spec))
        assert (name, undeclared, unlisted) == (name, [], [])
