# Sampler service image (CPU torch; for CUDA start from a pytorch/cuda base instead).
# UNTESTED here: docker does not run on the development machine.
FROM python:3.11-slim
WORKDIR /opt/dimsam
COPY pyproject.toml README.md ./
COPY shared_schemas shared_schemas
COPY services services
COPY planner_client planner_client
COPY sim sim
COPY experiments experiments
COPY dimsam_cli dimsam_cli
COPY deploy deploy
RUN pip install --no-cache-dir --extra-index-url https://download.pytorch.org/whl/cpu '.[sampler]' httpx \
    && useradd --system dimsam
COPY checkpoints checkpoints
USER dimsam
EXPOSE 8765 7447
HEALTHCHECK --interval=10s --timeout=3s CMD python -c "import httpx,sys; sys.exit(httpx.get('http://127.0.0.1:8765/readyz').status_code != 200)"
ENTRYPOINT ["dimsam", "serve"]
