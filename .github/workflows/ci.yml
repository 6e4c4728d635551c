# The same as .ci/run on a GitHub-hosted runner: the README's test command
# (inside a private network namespace, as the ICD's network rule asks), the
# linters, then the quick timing qualification (hil timing --quick, whose
# reports land in out/timing/: JUnit, JSON, the job summary and plots). The bus tests need unshare; as the runner user that takes an
# unprivileged user namespace, which Ubuntu 24.04's AppArmor restricts unless
# told otherwise, so the run goes through sudo.
name: ci

on:
  push:
  pull_request:

jobs:
  test:
    runs-on: ubuntu-24.04
    timeout-minutes: 45
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Timing tools (cyclictest, stress-ng)
        run: sudo apt-get update && sudo apt-get install -y rt-tests stress-ng
      - name: Tests and linters (.ci/run, as root for the namespace and SCHED_FIFO)
        run: sudo --preserve-env=PATH env CI=true bash .ci/run
      - name: Timing qualification summary
        if: always()
        run: test -f out/timing/summary.md && cat out/timing/summary.md >> "$GITHUB_STEP_SUMMARY" || true
      - name: Timing reports
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: timing
          path: out/timing/
          if-no-files-found: ignore
      - name: Keep what the run wrote
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: ci-output
          path: |
            out/
          if-no-files-found: ignore
