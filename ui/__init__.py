# SPDX-License-Identifier: GPL-3.0-or-later
"""Settings (PropertyGroups) and the sidebar panels."""

from . import panels, properties, segments

#: Registered before ``Object.elastic_anim`` is created.
PROPERTY_CLASSES = properties.CLASSES
#: Registered after the operators.
UI_CLASSES = panels.CLASSES + segments.UI_CLASSES
