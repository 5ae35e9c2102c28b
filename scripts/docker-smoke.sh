#!/usr/bin/env bash
# make docker-smoke: build the image and run the CI check in it (where a Docker engine exists).
#   1. docker build -t lwa4-avoid:smoke .
#   2. the headless check the Dockerfile documents, as the image's non-root user:
#      serve --headless-steps 5000 --fail-on collision,tracking-mm=5,limits
#   3. the warm start: a fresh container's first step (first_step_s of the JSON summary).
# Without a Docker engine it says so and exits 2, having built nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
IMAGE="${IMAGE:-lwa4-avoid:smoke}"
if ! command -v docker >/dev/null 2>&1; then
  echo "docker-smoke: no Docker engine here (the docker command is not installed); nothing was built" >&2
  exit 2
fi
if ! docker info >/dev/null 2>&1; then
  echo "docker-smoke: no Docker engine here (docker info failed: the daemon is not reachable); nothing was built" >&2
  exit 2
fi
docker build -t "$IMAGE" .
docker run --rm "$IMAGE" serve --headless-steps 5000 --fail-on collision,tracking-mm=5,limits | tail -n 1
user="$(docker run --rm --entrypoint id "$IMAGE" -u)"
if [ "$user" = "0" ]; then
  echo "docker-smoke: the image runs as root" >&2
  exit 1
fi
summary="$(docker run --rm "$IMAGE" serve --headless-steps 1 | tail -n 1)"
echo "docker-smoke: warm start: $(python3 -c 'import json, sys; print(json.loads(sys.argv[1])["first_step_s"])' "$summary") s to the first step of a fresh container"
echo "docker-smoke: passed"
