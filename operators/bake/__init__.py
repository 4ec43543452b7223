# SPDX-License-Identifier: GPL-3.0-or-later
"""The bake: operators, the three-phase job, its record and how it is taken back.

``operator`` (``elastic_anim.bake``, synchronous or modal with Esc), ``clear``
(``elastic_anim.clear_bake``), ``job`` (prepare / compute / commit of several objects),
``threads`` (Ctrl-C held back while writing, the worker thread's gate), ``record`` (what a
bake changed, Clear), ``rollback`` (snapshot that takes back a failed first bake), ``cache``
(the last trajectory of each object, reused when the inputs are bit-identical).
"""
