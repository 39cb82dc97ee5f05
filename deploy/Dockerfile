# The PlanRL image: one image for the learner, the actors and the evaluator (planrl <service>).
# Build from the repository root:  docker build -f deploy/Dockerfile -t planrl:latest .
FROM python:3.11-slim

# SUMO's GUI-less binaries (eclipse-sumo wheel) still link a few X and GL libraries.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 libxrender1 libxext6 libsm6 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/planrl
COPY pyproject.toml README.md ./
COPY common ./common
COPY services ./services
# torch first, then PlanRL and the rest. The default torch wheel is the CUDA build (several GB); for
# CPU-only actor machines pass PyTorch's CPU wheel index: --build-arg TORCH_INDEX_URL=<index url>.
ARG TORCH_INDEX_URL=
RUN pip install --no-cache-dir torch==2.13.0 ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} \
 && pip install --no-cache-dir .

# Checkpoints, evaluation results and logs: the compose file mounts the shared volume here.
VOLUME ["/data"]
ENV PYTHONUNBUFFERED=1
CMD ["planrl", "--help"]
