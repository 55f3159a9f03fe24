# Nightly (and on demand): .ci/nightly, i.e. `dio-bench nightly` on a fresh store; it fails on a
# regression against the committed baselines. Its leaderboards, export and benchmark JSON are
# kept as artifacts, pass or fail.
name: nightly
on:
  schedule:
    - cron: "17 2 * * *"
  workflow_dispatch:
jobs:
  nightly:
    runs-on: ubuntu-latest
    timeout-minutes: 120
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - run: bash .ci/nightly
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: nightly
          path: nightly/
