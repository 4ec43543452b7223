# SPDX-License-Identifier: GPL-3.0-or-later
"""The geometry-node group that moves the mesh by its cage (Compact squash).

For every vertex: offset = sum over its three cage nodes of weight * (node's evaluated
position - node's rest position), the nodes and weights read from the mesh's attributes
``INDEX_ATTRIBUTES`` / ``WEIGHT_ATTRIBUTE``, the rest positions from the cage's
``REST_ATTRIBUTE`` (shape keys move positions, not attributes). The offset is added to the
incoming positions, so the user's own shape keys keep working under the squash. Nothing is
bound or cached by Blender: the binding is the attributes (24 bytes a vertex).

Sockets are looked up by name among the enabled ones: node types with one socket per data
type (older Blenders) and those with one dynamic socket (newer ones) both work.
"""

from __future__ import annotations

import bpy

INDEX_ATTRIBUTES = ("ea_cage_a", "ea_cage_b", "ea_cage_c")
WEIGHT_ATTRIBUTE = "ea_cage_w"
REST_ATTRIBUTE = "ea_cage_rest"


def _socket(sockets, name: str):
    enabled = [s for s in sockets if s.name == name and getattr(s, "enabled", True)]
    return enabled[0] if enabled else sockets[name]


def _named(tree, data_type: str, name: str):
    node = tree.nodes.new("GeometryNodeInputNamedAttribute")
    node.data_type = data_type
    _socket(node.inputs, "Name").default_value = name
    return _socket(node.outputs, "Attribute")


def _vector_math(tree, operation: str, a, b=None, scale=None):
    node = tree.nodes.new("ShaderNodeVectorMath")
    node.operation = operation
    tree.links.new(a, node.inputs[0])
    if b is not None:
        tree.links.new(b, node.inputs[1])
    if scale is not None:
        tree.links.new(scale, _socket(node.inputs, "Scale"))
    return node.outputs[0]


def build_group(name: str, cage) -> bpy.types.NodeTree:
    """A new geometry-node group ``name`` reading ``cage`` (its space is the mesh's own)."""
    tree = bpy.data.node_groups.new(name, 'GeometryNodeTree')
    tree.interface.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    tree.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    if hasattr(tree, "is_modifier"):
        tree.is_modifier = True
    inputs = tree.nodes.new("NodeGroupInput")
    output = tree.nodes.new("NodeGroupOutput")
    info = tree.nodes.new("GeometryNodeObjectInfo")
    info.transform_space = 'ORIGINAL'          # parented with an identity: the mesh's space
    _socket(info.inputs, "Object").default_value = cage
    position = tree.nodes.new("GeometryNodeInputPosition").outputs[0]
    moved = _vector_math(tree, 'SUBTRACT', position, _named(tree, 'FLOAT_VECTOR', REST_ATTRIBUTE))
    weights = tree.nodes.new("ShaderNodeSeparateXYZ")
    tree.links.new(_named(tree, 'FLOAT_VECTOR', WEIGHT_ATTRIBUTE), weights.inputs[0])
    total = None
    for attribute, weight in zip(INDEX_ATTRIBUTES, weights.outputs):
        sample = tree.nodes.new("GeometryNodeSampleIndex")
        sample.data_type = 'FLOAT_VECTOR'
        sample.domain = 'POINT'
        tree.links.new(_socket(info.outputs, "Geometry"), _socket(sample.inputs, "Geometry"))
        tree.links.new(moved, _socket(sample.inputs, "Value"))
        tree.links.new(_named(tree, 'INT', attribute), _socket(sample.inputs, "Index"))
        part = _vector_math(tree, 'SCALE', _socket(sample.outputs, "Value"), scale=weight)
        total = part if total is None else _vector_math(tree, 'ADD', total, part)
    setter = tree.nodes.new("GeometryNodeSetPosition")
    tree.links.new(inputs.outputs[0], _socket(setter.inputs, "Geometry"))
    tree.links.new(total, _socket(setter.inputs, "Offset"))
    tree.links.new(_socket(setter.outputs, "Geometry"), output.inputs[0])
    return tree
