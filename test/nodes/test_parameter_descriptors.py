"""The force controller and the estimator declare each parameter as their PARAMETERS spec says.

test/nodes/test_declared_parameters.py holds the names each node declares to its spec, and
test/test_parameter_docs.py the docs' tables; these hold what each declaration carries: its
range, read-only flag, description and default, a templated one (``fingertips.<name>.diameter``)
for every instance.
"""

from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor

from softgrip_ros.model.estimator import MODEL_PARAMETERS
from softgrip_ros.nodes import force_controller, stiffness_estimator

#: rclpy's own, on every node.
RCLPY_OWN = {'use_sim_time', 'start_type_description_service'}


def declared(node) -> dict[str, tuple[object, ParameterDescriptor]]:
    names = node.list_parameters([], 10).names
    return {name: (node.get_parameter(name).value, node.describe_parameter(name))
            for name in names if name not in RCLPY_OWN}


def assert_declared_as_specified(node, spec) -> None:
    found = declared(node)
    for name, (value, descriptor) in found.items():
        matches = [p for p in spec if p.matches(name)]
        assert len(matches) == 1, f'{name} matches {len(matches)} entries of PARAMETERS'
        param = matches[0]
        assert descriptor.read_only == param.read_only, name
        assert descriptor.description.startswith(param.description), name
        if param.kind == 'number':
            bounds = descriptor.floating_point_range[0]
            assert (bounds.from_value, bounds.to_value) == (param.low, param.high), name
        elif param.kind == 'integer':
            bounds = descriptor.integer_range[0]
            assert (bounds.from_value, bounds.to_value) == (param.low, param.high), name
        if param not in MODEL_PARAMETERS:  # those default to the rig file's values
            assert value == param.default, name
    assert all(any(p.matches(name) for name in found) for p in spec if p.is_template)


def test_the_force_controller_declares_its_spec(ros):
    node = force_controller.ForceControllerNode(context=ros)
    try:
        assert_declared_as_specified(node, force_controller.PARAMETERS)
    finally:
        node.destroy_node()


def test_the_estimator_declares_its_spec_with_one_model_set_per_fingertip(ros):
    node = stiffness_estimator.StiffnessEstimatorNode(context=ros)
    try:
        assert_declared_as_specified(node, stiffness_estimator.PARAMETERS)
        names = set(declared(node))
        assert {'fingertips.moving.diameter', 'fingertips.fixed.poisson_ratio',
                'contact_model.source'} <= names
    finally:
        node.destroy_node()

