# SPDX-License-Identifier: GPL-3.0-or-later
"""The squash at every contact (BEM elasticity) baked onto shape keys.

``compute`` (the engine's ``Squash`` on a bake's trajectory; changes nothing), ``keys``
(shape keys ``EA <frame>`` and their curves: write, clear), ``disk_cache`` (the BEM cache
folder and its budget).
"""
