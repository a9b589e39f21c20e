"""One module per command group; each has `register(app)` and imports heavy libraries lazily."""
