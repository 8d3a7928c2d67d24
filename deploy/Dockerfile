# syntax=docker/dockerfile:1
# Sampler service image: `dimsam serve` (HTTP /v1, /healthz, /readyz, /metrics on 8765, plus a
# Zenoh session) on the committed checkpoints (safetensors + JSON, checked against their sha256).
# Build from the repository root (deploy/Dockerfile.dockerignore limits the context):
#   CPU:  docker build -f deploy/Dockerfile -t dimsam-sampler:cpu .
#   CUDA: docker build -f deploy/Dockerfile -t dimsam-sampler:cuda \
#           --build-arg TORCH_INDEX_URL=https://pypi.org/simple .
# PyPI's Linux x86_64 torch wheel is the CUDA build and brings the CUDA runtime as nvidia-*
# wheels, so both variants start from python:3.11-slim; a CUDA container needs only the host's
# NVIDIA driver and the NVIDIA Container Toolkit (docker run --gpus all, or nvidia.com/gpu in k8s).
ARG PYTHON_IMAGE=python:3.11-slim

# --- build: a virtualenv with the `sampler` extra, then the project (editable, /opt/dimsam) ---
FROM ${PYTHON_IMAGE} AS build
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH
RUN python -m venv /opt/venv
WORKDIR /opt/dimsam
# Dependencies in their own layer (re-run only when pyproject.toml changes); torch alone from its
# index (CPU or CUDA build), everything else from PyPI.
COPY pyproject.toml README.md ./
COPY deploy/requirements.py deploy/requirements.py
RUN python deploy/requirements.py sampler --only torch > /tmp/torch.txt \
    && python deploy/requirements.py sampler --exclude torch > /tmp/rest.txt \
    && pip install --index-url "$TORCH_INDEX_URL" -r /tmp/torch.txt \
    && pip install -r /tmp/rest.txt
# `dimsam serve` needs only these packages (tests/deploy checks it imports nothing else).
COPY shared_schemas shared_schemas
COPY services services
COPY dimsam_cli dimsam_cli
RUN pip install --no-deps -e .

# --- runtime: the virtualenv and the source, no pip cache or build files, a non-root user ---
FROM ${PYTHON_IMAGE}
RUN useradd --system --uid 10001 --user-group --no-create-home --home-dir /tmp dimsam
COPY --from=build /opt/venv /opt/venv
COPY --from=build /opt/dimsam /opt/dimsam
WORKDIR /opt/dimsam
COPY checkpoints checkpoints
COPY deploy/sampler-zenoh.json5 deploy/sampler-zenoh.json5
ENV PATH=/opt/venv/bin:$PATH \
    HOME=/tmp \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1
# The service binds 127.0.0.1 unless told otherwise, which no one outside the container can
# reach, so the image binds every interface. That makes a token REQUIRED: run it with
# DIMSAM_API_TOKEN set from a secret (docker --env-file, a k8s Secret), never as an argument.
ENV DIMSAM_HOST=0.0.0.0 \
    DIMSAM_HTTP_PORT=8765 \
    DIMSAM_CHECKPOINTS=/opt/dimsam/checkpoints
USER 10001:10001
EXPOSE 8765
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('DIMSAM_HTTP_PORT', '8765'), timeout=2)"]
ENTRYPOINT ["dimsam", "serve"]
