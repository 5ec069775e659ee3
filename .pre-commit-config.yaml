# pre-commit install   # then ruff lints and formats, and mypy checks, every commit (as .ci/run)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff
      - id: ruff-format
  # mypy with the project's own environment (pip install -e ".[dev]"): an isolated hook env
  # would lack torch, casadi and the stubs, and check something other than what .ci/run checks.
  - repo: local
    hooks:
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false  # the files come from pyproject's [tool.mypy]
