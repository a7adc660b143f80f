# The run service: docker build -t auv-ppc . && docker run -p 8000:8000 -v auv-ppc-data:/data auv-ppc
#
# Any image with Python 3.11+ and its venv module can be the base: python:3.11-slim (its python3
# in /usr/local/bin), or Debian bookworm with python3-venv (in /usr/bin), which
# scripts/image_check.sh builds from a local debootstrap. Both stages use the same base, so the
# venv built in the first runs in the second.
ARG BASE_IMAGE=python:3.11-slim

# --- build: the runtime dependencies, pinned by constraints.txt, and the package itself --------
FROM ${BASE_IMAGE} AS build
WORKDIR /app
COPY pyproject.toml README.md constraints.txt ./
COPY sim_core ./sim_core
COPY studies ./studies
COPY server ./server
COPY web ./web
COPY auv_ppc ./auv_ppc
# .ci/run's install steps, with two differences that make it a runtime image: no test extras,
# and a regular (not editable) install, so the venv alone holds the service (pip's cache stays
# in this stage, which the image does not keep). Then the venv's setuptools goes: the one
# ensurepip put there, not pinned nor audited, with known advisories, and used by nothing at
# run time (the package was built with a setuptools of its own, in pip's build isolation).
RUN python3 -m venv .venv \
    && .venv/bin/python -m pip install --quiet -c constraints.txt --upgrade pip \
    && .venv/bin/python -m pip install --quiet -c constraints.txt . \
    && .venv/bin/python -m pip uninstall --quiet --yes setuptools

# --- runtime: the venv, and no source tree, build tools or test packages -----------------------
FROM ${BASE_IMAGE}
WORKDIR /app
COPY --from=build /app/.venv /app/.venv

# numba's compile cache is built into the image, so no container compiles at start
# (sim_core/_jit.py: the cache is keyed on the sources, and safe to delete)
ENV NUMBA_CACHE_DIR=/app/numba-cache
RUN /app/.venv/bin/python -c "from sim_core.simulate import warm_up; warm_up()"

# a non-root user owns the data directory (the SQLite database) and the compile cache
RUN useradd --create-home --uid 10001 auv \
    && mkdir -p /data \
    && chown auv:auv /data \
    && chown -R auv:auv /app/numba-cache
USER auv
ENV PATH=/app/.venv/bin:$PATH \
    AUV_PPC_DATA_DIR=/data \
    PYTHONUNBUFFERED=1
VOLUME ["/data"]
EXPOSE 8000
# healthy only once every worker has compiled the simulation and takes runs (/api/health
# "ready"); `auv-ppc health` exits 1 while they warm up or a dead one is being replaced
HEALTHCHECK --interval=30s --timeout=10s --start-period=120s \
    CMD ["auv-ppc", "health", "--timeout", "5"]
# every interface, so a token is required (README "Security"): pass it, `-e AUV_PPC_TOKEN=...`,
# or read the one generated at start from the log (`docker logs`: the start URL carries it);
# /api/health, which the HEALTHCHECK asks, is open without it
CMD ["auv-ppc", "serve", "--host", "0.0.0.0"]
