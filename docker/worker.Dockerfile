# A GPU worker. PyPI's torch wheel is the CUDA build and brings the CUDA libraries it needs;
# the host's NVIDIA driver comes in through the container toolkit.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    SOAC_DATA_DIR=/data \
    MPLBACKEND=Agg

WORKDIR /app
# Every package at the version CI tested (requirements.lock), torch's the CUDA build of it.
COPY requirements.lock ./
RUN pip install -r requirements.lock
COPY pyproject.toml README.md ./
COPY soac ./soac
COPY service ./service
COPY worker ./worker
RUN pip install --no-deps .

RUN useradd --create-home --uid 10001 soac && mkdir -p /data && chown soac /data
USER 10001
VOLUME ["/data"]
# The container sees only the GPUs it reserved; index 0 is the first of them.
CMD ["soac", "worker", "--gpu", "0"]
