"""The PilotNet explorer: a viser GUI over pilotnet/ (monitor, layers, shift test, 3D view, export)."""
