# A GPU worker: the CUDA build of PyTorch from its official runtime image.
FROM pytorch/pytorch:2.5.1-cuda12.4-cudnn9-runtime

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    SOAC_DATA_DIR=/data \
    MPLBACKEND=Agg

WORKDIR /app
COPY pyproject.toml README.md ./
COPY soac ./soac
COPY service ./service
COPY worker ./worker
# torch is already in the image; pip sees it satisfies the pin and leaves it alone.
RUN pip install .

RUN useradd --create-home --uid 10001 soac && mkdir -p /data && chown soac /data
USER 10001
VOLUME ["/data"]
# The container sees only the GPUs it reserved; index 0 is the first of them.
CMD ["soac", "worker", "--gpu", "0"]
