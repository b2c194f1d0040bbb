"""tracker layer (see DESIGN.md)."""
