# `pre-commit install` once (pre-commit is not a project dependency); the hooks use the tools that
# `make test` or `make lint` installed in .venv, at the versions pyproject.toml pins.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (pilotnet, app)
        # The whole configured tree, not the staged files: a change can break a module it imports.
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        types_or: [python, pyi]
