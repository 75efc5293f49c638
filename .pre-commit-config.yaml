# pre-commit install  (or: pre-commit run --all-files). The same checks as CONTRIBUTING.md asks for
# before committing, except pytest; mypy and lint-imports run on the whole package (no file list).
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
  - repo: local
    hooks:
      - id: mypy
        name: mypy rdverify
        entry: mypy rdverify
        language: system
        types: [python]
        pass_filenames: false
      - id: lint-imports
        name: lint-imports (layer contracts)
        entry: lint-imports
        language: system
        types: [python]
        pass_filenames: false
