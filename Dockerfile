# lasernav: one image for every service (router, sim, slam, planner, tui, a1m8).
#   docker build -t lasernav .          docker compose up        (see docs/deploy.md)
# The entrypoint is the `lasernav` command; a container's command is the subcommand,
# e.g. `docker run --rm lasernav sim --map maps/maze.yaml`. Bus flags come from LASERNAV_* env vars.
# Raspberry Pi, the A1M8 driver only: `docker build --target pi -t lasernav-pi .` (no OpenCV,
# no Textual, no numba: requirements-pi.txt). The default target (the last stage) is the full image.

# ---- pi: the driver alone, slim ----------------------------------------------------------------
FROM python:3.11-slim AS pi

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore

RUN useradd --create-home --uid 10001 --user-group --groups dialout lasernav
WORKDIR /opt/lasernav
COPY requirements-pi.txt ./
RUN pip install -r requirements-pi.txt
# requirements.txt is not installed here: it only gives `lasernav sim` & co. the pinned package to name
COPY requirements.txt pyproject.toml README.md ./
COPY schemas ./schemas
COPY services ./services
COPY maps ./maps
RUN pip install -r requirements-pi.txt && pip install --no-deps . && rm -rf build ./*.egg-info
USER lasernav
ENTRYPOINT ["lasernav"]
CMD ["a1m8", "--help"]

# ---- full: every service (the default target) ----------------------------------------------------
FROM python:3.11-slim AS full

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore

# Non-root user; `dialout` lets it open the lidar's serial device (compose maps it in).
# /var/lib/lasernav: SLAM's saved maps and autosaves (a compose volume), owned by that user.
RUN useradd --create-home --uid 10001 --user-group --groups dialout lasernav \
    && install -d -o lasernav -g lasernav /var/lib/lasernav/maps /var/lib/lasernav/state /var/cache/lasernav/numba
# numba's machine code of the SLAM / planner / explore kernels: filled at build time (below), so a
# container loads them (~0.4 s) instead of compiling with LLVM at every start (~3-15 s)
ENV NUMBA_CACHE_DIR=/var/cache/lasernav/numba

WORKDIR /opt/lasernav

# Pinned dependencies in their own layer: cached while only the code changes.
COPY requirements.txt ./
RUN pip install -r requirements.txt

# The code and the bundled maps (installed to <prefix>/share/lasernav/maps, found by name:
# `--map maze`), then the same install command as the README (dependencies already satisfied).
COPY pyproject.toml README.md ./
COPY schemas ./schemas
COPY services ./services
COPY tui ./tui
COPY maps ./maps
RUN pip install -r requirements.txt && pip install --no-deps . && rm -rf build ./*.egg-info

USER lasernav
# from / so that the installed package is imported (the cache is keyed by the source file's path)
RUN cd / && python -m services.jit
# Bus settings (LASERNAV_MODE, LASERNAV_CONNECT, ...) are set per service in docker-compose.yml.
EXPOSE 7447/tcp
ENTRYPOINT ["lasernav"]
CMD ["--help"]
