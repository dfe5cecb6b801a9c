"""Command-line interface (typer). One module per command group; ``main`` is the entry point."""
