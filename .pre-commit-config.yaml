# Commit hooks (CONTRIBUTING.md, "Pre-commit hooks"): local hooks that run the tools of the
# active environment, so they work offline from the project's venv.
#   . .venv/bin/activate && pre-commit install     # once
#   pre-commit run --all-files                     # the whole tree
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
        require_serial: true
      # the packages and settings of pyproject.toml's [tool.mypy], not the changed files
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        types_or: [python, pyi]
        pass_filenames: false
        require_serial: true
