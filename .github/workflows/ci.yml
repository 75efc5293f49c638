name: CI

on: [push, pull_request]

jobs:
  test:
    runs-on: ubuntu-latest
    strategy:
      fail-fast: false
      matrix:
        python: ["3.11", "3.13"]
        hypothesis: ["6.155.2", "latest"]  # the oldest supported and the newest release
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: ${{ matrix.python }}
      - name: Hypothesis ${{ matrix.hypothesis }}
        run: |
          if [ "${{ matrix.hypothesis }}" = latest ]; then
            pip install -U hypothesis
          else
            pip install "hypothesis==${{ matrix.hypothesis }}"
          fi
      - run: ./.ci/run
