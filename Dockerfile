# The run service: docker build -t auv-ppc . && docker run -p 8000:8000 -v auv-ppc-data:/data auv-ppc
FROM python:3.11-slim

WORKDIR /app
COPY pyproject.toml README.md ./
COPY sim_core ./sim_core
COPY server ./server
COPY web ./web
COPY auv_ppc ./auv_ppc

# the same install steps as .ci/run
RUN python3 -m venv .venv \
    && .venv/bin/python -m pip install --quiet --upgrade pip \
    && .venv/bin/python -m pip install --quiet -e '.[test]'

# numba's compile cache is built into the image, so no container compiles at start
# (sim_core/_jit.py: the cache is keyed on the sources, and safe to delete)
ENV NUMBA_CACHE_DIR=/app/numba-cache
RUN .venv/bin/python -c "from sim_core.simulate import warm_up; warm_up()"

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
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4)"]
CMD ["auv-ppc", "serve", "--host", "0.0.0.0"]
