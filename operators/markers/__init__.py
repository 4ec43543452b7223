# SPDX-License-Identifier: GPL-3.0-or-later
"""Collision markers in the viewport and what the artist does with them.

``objects`` (marker Empties, path curves, written after a bake), ``segments`` (the per-bounce
list after a bake: constants, targets, residuals), ``pins`` (pinned markers), ``guard`` (the
"we are writing" guard), ``handler`` (the depsgraph handler noticing dragged markers, the
bounce-edited hook), ``scheduler`` (the deferred refit / rebake and its timer).
"""
