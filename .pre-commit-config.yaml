# The same checks as `make lint` (and .ci/run), run by pre-commit before each commit:
#   pip install pre-commit && pre-commit install
# Local hooks on the project's own .venv, so nothing is fetched and the versions are the pinned ones.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check
        language: system
        types: [python]
      - id: mypy
        name: make lint (mypy)
        entry: make lint
        language: system
        pass_filenames: false
        types: [python]
