"""The explorer's own assets, installed as the data package `app.static` (see pyproject.toml)."""
