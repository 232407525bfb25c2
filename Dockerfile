# nerfslam-bench: one image, two targets; the worker in a CPU and a CUDA build (docs/deploy.md).
#   docker build --target api -t nerfslam-api .
#   docker build --target worker -t nerfslam-worker .                                  (CPU torch)
#   docker build --target worker --build-arg TORCH_BUILD=cuda -t nerfslam-worker-cuda .   (CUDA torch)
ARG PYTHON_VERSION=3.11
# cpu: PyTorch's CPU index (PyPI has no CPU-only Linux wheel); cuda: PyPI's own Linux wheel, the CUDA build with
# its nvidia-* runtime wheels (the cu124 index has no 2.13.0)
ARG TORCH_BUILD=cpu

FROM python:${PYTHON_VERSION}-slim AS base
ARG TORCH_VERSION=2.13.0
ARG TORCH_BUILD
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    NERFSLAM_DATA_DIR=/data NERFSLAM_ARTIFACT_DIR=/artifacts
# what the open3d and torch wheels load and do not ship (the list of scripts/system-deps.sh --runtime, checked
# by tests/deploy/test_system_libraries.py); curl for the health check
RUN apt-get update && apt-get install -y --no-install-recommends \
        libusb-1.0-0 libudev1 libidn2-0 libgl1 libegl1 libx11-6 libgomp1 curl \
    && rm -rf /var/lib/apt/lists/*
RUN useradd --create-home --uid 1000 nerfslam && mkdir -p /data /artifacts /datasets \
    && chown nerfslam /data /artifacts /datasets
WORKDIR /app
# cpu: PyTorch's CPU wheel index; cuda: pip's default index, whose Linux wheel is the CUDA build
RUN case "${TORCH_BUILD}" in \
        cpu) index_args="--index-url https://download.pytorch.org/whl/cpu" ;; \
        cuda) index_args="" ;; \
        *) echo "TORCH_BUILD must be cpu or cuda, not '${TORCH_BUILD}'" >&2; exit 1 ;; \
    esac \
    && pip install $index_args "torch==${TORCH_VERSION}"
# the dependency layer: only the runtime lock is copied before it, so a code change does not reinstall it; the
# test toolchain (requirements/test.txt) stays out of the images
COPY requirements/runtime.txt requirements/runtime.txt
RUN pip install --require-hashes -r requirements/runtime.txt
COPY pyproject.toml README.md alembic.ini ./
COPY engine engine
COPY server server
COPY worker worker
COPY web web
COPY migrations migrations
RUN pip install --no-deps -e . && pip check
USER nerfslam

FROM base AS api
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=5 \
    CMD curl -fsS http://127.0.0.1:8000/api/v1/health || exit 1
CMD ["nerfslam", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]

FROM base AS worker
ARG TORCH_BUILD
# the worker's kind is its torch build: it takes runs from the queue evaluation.<kind> (docs/deploy.md)
ENV NERFSLAM_WORKER_KIND=${TORCH_BUILD}
# concurrency 1 per container: one GPU (or the CPU) per run; scale with --scale worker=N. No -Q: the worker
# consumes the queue of its kind (worker/celery_app.py prepare_worker)
HEALTHCHECK --interval=30s --timeout=10s --start-period=60s --retries=3 \
    CMD celery -A worker.celery_app inspect ping -d "celery@$HOSTNAME" || exit 1
CMD ["celery", "-A", "worker.celery_app", "worker", "-c", "1", "--loglevel", "INFO"]
