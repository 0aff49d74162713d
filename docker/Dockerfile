# ANGEL: one image for the coordinator (`angel up`) and the workers (`angel worker`).
# Build from the repository root (compose.yaml does this):
#   docker build -f docker/Dockerfile -t angel:local .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# torch first, from PyTorch's CPU index: the default index would pull a multi-GB CUDA build.
# The version is the one pyproject.toml pins, so `pip install .` below keeps it.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

WORKDIR /opt/angel
COPY pyproject.toml README.md ./
COPY angel ./angel
COPY mammoth_core ./mammoth_core
COPY workers ./workers
COPY descriptors ./descriptors
RUN pip install . && rm -rf build *.egg-info

# Run unprivileged. /runs is the coordinator's run store (a volume in compose.yaml); a worker
# keeps its data cache and pause flags under /home/angel/.cache/angel.
RUN useradd --create-home --uid 1000 angel && mkdir /runs /data && chown angel:angel /runs /data
USER angel
WORKDIR /runs

# The router's port (angel up --listen tcp/0.0.0.0:7447).
EXPOSE 7447

ENTRYPOINT ["angel"]
CMD ["--help"]
