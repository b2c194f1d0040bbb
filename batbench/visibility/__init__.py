"""visibility layer (see DESIGN.md)."""
