# The API: FastAPI under uvicorn. It never trains, so it takes PyTorch's CPU wheel.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    SOAC_DATA_DIR=/data \
    SOAC_HOST=0.0.0.0 \
    SOAC_PORT=8000

WORKDIR /app
# Every package at the version CI tested (requirements.lock); torch's CPU build of that
# version from PyTorch's index, as its local version (+cpu) ranks above PyPI's CUDA build.
COPY requirements.lock ./
RUN pip install --extra-index-url https://download.pytorch.org/whl/cpu -r requirements.lock
COPY pyproject.toml README.md ./
COPY soac ./soac
COPY service ./service
COPY worker ./worker
RUN pip install --no-deps .

RUN useradd --create-home --uid 10001 soac && mkdir -p /data && chown soac /data
USER 10001
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s CMD ["python", "-c", "import urllib.request,os; urllib.request.urlopen(f'http://127.0.0.1:{os.environ[\"SOAC_PORT\"]}/healthz')"]
# --workers 0: the API only; workers are their own containers.
CMD ["soac", "serve", "--workers", "0"]
