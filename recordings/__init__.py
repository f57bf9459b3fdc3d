"""The bundled drive logs, installed as the data package `pilotnet.recordings` (see pyproject.toml)."""
