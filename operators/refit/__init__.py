# SPDX-License-Identifier: GPL-3.0-or-later
"""Refitting the bounces to the dragged markers.

``run`` (the refit of one object, top-down), ``operator`` (``elastic_anim.refit``), ``reset``
(``reset_markers``, ``reset_parameters``), ``pin`` (``toggle_pin``), ``base`` (the object those
operators work on).
"""
