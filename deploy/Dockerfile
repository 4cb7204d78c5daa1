# One image for every role: `hmcpso-worker` (the default command), `hmcpso-master`, and
# `hmcpso batch` (deploy/kubernetes-indexed-job.yaml; docs/deploy.md).
#   docker build -f deploy/Dockerfile -t hmcpso-dist .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1

WORKDIR /opt/hmcpso
COPY pyproject.toml README.md ./
COPY hmcpso_dist ./hmcpso_dist
COPY master ./master
COPY workers ./workers
RUN pip install . && useradd --create-home --uid 10001 hmcpso
USER hmcpso
WORKDIR /home/hmcpso

# The master listens here (HMCPSO_BIND); workers connect out to HMCPSO_MASTER.
EXPOSE 5750
CMD ["hmcpso-worker"]
