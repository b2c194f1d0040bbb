"""ipywidgets + ipympl apps (DESIGN.md layer): not built yet.

The interactive workbench (step through a flight, click markers, correct the tracker) will live
here; it will hold UI state only and drive :class:`batbench.Tracker` and :mod:`batbench.viz`.
Until then the notebooks in ``notebooks/`` show the same workflow with plain calls.
"""
