# lwa4-avoid: the interactive server in a slim Python image.
#   docker build -t lwa4-avoid .
#   docker run --rm -p 127.0.0.1:8080:8080 lwa4-avoid                  # http://127.0.0.1:8080
#   docker run --rm lwa4-avoid serve --headless-steps 5000 \
#       --fail-on collision,tracking-mm=5,limits                       # CI: JSON summary; exit 1 names a broken criterion
# `make docker-smoke` (scripts/docker-smoke.sh) builds the image and runs that check.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    LWA4_AVOID_CACHE_DIR=/opt/lwa4-avoid/numba \
    NUMBA_CPU_NAME=generic \
    MPLCONFIGDIR=/tmp/matplotlib

WORKDIR /src
COPY pyproject.toml README.md ./
COPY robot ./robot
COPY app ./app
# Install, then compile the kernels at build time into a cache folder outside the package, for
# a generic CPU (numba's cache is tied to the CPU it was compiled for), so that a fresh
# container starts warm. The cache folder belongs to the user the image runs as (numba needs
# a writable cache folder even to load from it); the installed package is made read-only.
# tests/test_install.py reproduces these steps without a Docker engine.
RUN pip install . \
    && useradd --create-home --uid 1000 lwa4 \
    && lwa4-avoid compile \
    && chown -R lwa4 /opt/lwa4-avoid \
    && site="$(python -c 'import pathlib, robot; print(pathlib.Path(robot.__file__).parent.parent)')" \
    && chmod -R a-w "$site/robot" "$site/app" \
    && mkdir -p /data \
    && chown lwa4 /data \
    && rm -rf /src

# Exports (CSV, .viser recordings) land in /data/out/exports; mount a volume there to keep them.
WORKDIR /data
USER lwa4
EXPOSE 8080
# Exec form: the server is PID 1 and gets SIGTERM from `docker stop` (it stops within 1 s).
ENTRYPOINT ["lwa4-avoid"]
# Inside a container the server must listen on all interfaces to be reachable through -p;
# publish it on the host's loopback only (-p 127.0.0.1:8080:8080) unless you mean to share it.
CMD ["serve", "--host", "0.0.0.0"]
