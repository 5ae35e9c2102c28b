# Hosted CI: the test command on Debian (Chromium for the browser tests), the image's smoke
# check with a Docker engine, and the static gallery built as an artifact.
name: ci
on:
  push:
  pull_request:

jobs:
  test:
    runs-on: ubuntu-latest
    # Debian, as the project's machines: Chromium at /usr/bin/chromium for the browser tests.
    container: python:3.11-bookworm
    env:
      CI: "1"
    steps:
      - uses: actions/checkout@v4
      - name: Chromium and fonts
        run: apt-get update -qq && apt-get install -y -qq chromium fonts-dejavu-core
      - name: make test (lint, format, types, the suite)
        run: make test
      - name: headless CI check
        run: .venv/bin/lwa4-avoid serve --headless-steps 5000 --fail-on collision,tracking-mm=5,limits
      - name: gallery (static site of recorded scenes)
        run: .venv/bin/lwa4-avoid gallery --out out/gallery
      - uses: actions/upload-artifact@v4
        with:
          name: gallery
          path: out/gallery

  docker:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - name: make docker-smoke (build the image, headless check as its non-root user, warm start)
        run: make docker-smoke
