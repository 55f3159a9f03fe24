# Nightly (and on demand): .ci/nightly at the reduced budget, with its leaderboards, export and
# benchmark JSON kept as artifacts.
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
