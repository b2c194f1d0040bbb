"""ipywidgets + ipympl apps (DESIGN.md layer): the notebook workbench.

:class:`Workbench` steps through a flight in JupyterLab: click markers to initialise, track,
click where the tracker slips, look at joint angles with their ±2σ bands, save. It holds UI
state only and drives :class:`batbench.Tracker` and :mod:`batbench.viz`.

``import batbench.widgets`` stays light: ipywidgets, ipympl and matplotlib load when a
Workbench is made (``batbench.widgets.Workbench`` is looked up lazily).
"""

from __future__ import annotations

import importlib

__all__ = ["Workbench", "display_to_image", "image_to_display"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module("batbench.widgets.workbench"), name)
    raise AttributeError(f"module 'batbench.widgets' has no attribute {name!r}")
