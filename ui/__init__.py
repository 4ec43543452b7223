# SPDX-License-Identifier: GPL-3.0-or-later
"""Settings (PropertyGroups) and the sidebar panels; never imports ``operators``.

Modules: ``properties`` (``Object.elastic_anim``), ``segments`` (per-bounce constants and
pins), ``fields`` (property definitions shared by both), ``panels`` (Bake, Physics, Launch,
Squash), ``direct`` (the bounce list and the Direct panel), ``idnames`` (every operator and
panel idname), ``hooks`` (property updates that call into the operators), ``preferences`` (the bake's
time and memory budgets).
"""

from . import direct, panels, preferences, properties

#: Registered before ``Object.elastic_anim`` is created.
PROPERTY_CLASSES = properties.CLASSES
#: Registered after the operators.
UI_CLASSES = panels.CLASSES + direct.CLASSES + preferences.CLASSES
