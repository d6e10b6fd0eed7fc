# Multi-stage image: build the wheel, then a slim runtime with the OSMesa libraries.
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY estimator estimator
COPY app app
RUN pip wheel --no-cache-dir -w /wheels .

FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libosmesa6 libgl1 \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir /wheels/*.whl && rm -rf /wheels
COPY configs /app/configs
WORKDIR /app
ENV PYOPENGL_PLATFORM=osmesa VFS_CACHE_DIR=/data/cache
VOLUME /data
ENTRYPOINT ["vfs"]
CMD ["--help"]
