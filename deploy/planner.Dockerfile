# syntax=docker/dockerfile:1
# Planner image, no torch: `dimsam plan` (TAMP with pyperplan / Fast Downward, OMPL and PyBullet)
# against a sampler service reached over Zenoh or HTTP. Build from the repository root
# (deploy/planner.Dockerfile.dockerignore limits the context):
#   docker build -f deploy/planner.Dockerfile -t dimsam-planner .
#   docker run --rm -e DIMSAM_API_TOKEN dimsam-planner \
#       plan --task close --service zenoh/tcp/ROUTER:7447 --json
ARG PYTHON_IMAGE=python:3.11-slim

# --- build: a virtualenv with the `planner` extra (binary wheels only), then the project ---
FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH
RUN python -m venv /opt/venv
WORKDIR /opt/dimsam
COPY pyproject.toml README.md ./
COPY deploy/requirements.py deploy/requirements.py
RUN python deploy/requirements.py planner > /tmp/planner.txt \
    && pip install --only-binary=:all: -r /tmp/planner.txt
# services/ is copied because the CLI imports its torch-free parts (the training stage table);
# nothing on the planner side imports torch (tests/deploy and tests/test_import_boundaries.py).
COPY shared_schemas shared_schemas
COPY services services
COPY planner_client planner_client
COPY sim sim
COPY experiments experiments
COPY dimsam_cli dimsam_cli
RUN pip install --no-deps -e .

# --- runtime ---
FROM ${PYTHON_IMAGE}
RUN useradd --system --uid 10001 --user-group --no-create-home --home-dir /tmp dimsam
COPY --from=build /opt/venv /opt/venv
COPY --from=build /opt/dimsam /opt/dimsam
WORKDIR /opt/dimsam
# Generated door assets (URDF + meshes) go to DIMSAM_ASSET_DIR; /tmp stays writable under a
# read-only root filesystem (mount an emptyDir there in k8s).
ENV PATH=/opt/venv/bin:$PATH \
    HOME=/tmp \
    MPLCONFIGDIR=/tmp/matplotlib \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    DIMSAM_ASSET_DIR=/tmp/dimsam-assets
USER 10001:10001
# A batch job, not a server: nothing to probe. The token for the service comes from
# DIMSAM_API_TOKEN in the environment.
HEALTHCHECK NONE
ENTRYPOINT ["dimsam"]
CMD ["plan", "--help"]
