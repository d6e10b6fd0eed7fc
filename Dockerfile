# The console (`vfs serve`) in a container. Two stages: the build stage makes the virtual
# environment; the runtime stage has only what running needs (OSMesa for off-screen
# rendering). Kept in step with the Makefile's install steps: same Debian libraries, same
# `pip install` of the project.
#
#   docker build -t vfs .
#   docker run -p 8000:8000 -p 8080:8080 -e VFS_TOKEN=<secret> -v vfs-data:/data vfs
#
# Listening beyond loopback needs a token (VFS_TOKEN); without one the server refuses to start.

FROM python:3.11-slim-bookworm AS build
RUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        build-essential && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/vfs
COPY pyproject.toml README.md ./
COPY estimator ./estimator
COPY app ./app
RUN python -m venv /opt/vfs/.venv \
    && /opt/vfs/.venv/bin/pip install -q --upgrade pip \
    && /opt/vfs/.venv/bin/pip install -q .

FROM python:3.11-slim-bookworm AS runtime
RUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        libosmesa6 libgl1 && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/vfs
COPY --from=build /opt/vfs/.venv /opt/vfs/.venv
# The service reads web/ and configs/ beside the installed packages' source tree.
COPY estimator ./estimator
COPY app ./app
COPY web ./web
COPY configs ./configs
ENV PATH=/opt/vfs/.venv/bin:$PATH \
    PYTHONPATH=/opt/vfs \
    PYOPENGL_PLATFORM=osmesa \
    VFS_HOST=0.0.0.0 \
    VFS_PORT=8000 \
    VFS_VIEWER_PORT=8080 \
    VFS_DATA_DIR=/data \
    VFS_CACHE_DIR=/data/cache
VOLUME /data
EXPOSE 8000 8080
HEALTHCHECK --interval=30s --timeout=5s CMD python -c "import urllib.request,os; urllib.request.urlopen('http://127.0.0.1:%s/api/health' % os.environ['VFS_PORT'])"
CMD ["vfs", "serve"]
