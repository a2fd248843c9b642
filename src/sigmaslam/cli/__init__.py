"""Command-line interface (app layer)."""
