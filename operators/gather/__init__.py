# SPDX-License-Identifier: GPL-3.0-or-later
"""Reading a bake's inputs from Blender and checking them (changes nothing).

``inputs`` (``gather``: object, settings, scene -> ``BakeInputs``), ``checks`` (what cannot be
baked, with messages that say what to do), ``collider`` (the Floor -> a plane), ``errors``
(``BakeInputError``, ``MeshInputError``), ``problem_edges`` (the operator selecting the edges
that keep a mesh from being closed).
"""
