# One image for the API and the workers (the command picks the role).
#   docker build -f deploy/Dockerfile -t psfa .
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    PYOPENGL_PLATFORM=egl PSFA_DATA_DIR=/var/lib/psfa

# EGL/Mesa for offscreen rendering, espeak-ng for synthetic speech, ffmpeg for media tools
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      libegl1 libgl1 libgl1-mesa-dri espeak-ng libespeak-ng1 ffmpeg \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml README.md ./
COPY psfa ./psfa
COPY service ./service
COPY worker ./worker
# torch CPU wheel from the PyTorch index; mediapipe pulls the GUI opencv, replaced by the headless one
RUN pip install --extra-index-url https://download.pytorch.org/whl/cpu . \
 && pip install --force-reinstall --no-deps opencv-contrib-python-headless==4.11.0.86 \
 && pip check

RUN useradd --system --uid 10001 --home /var/lib/psfa psfa && mkdir -p /var/lib/psfa && chown psfa /var/lib/psfa
USER psfa
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s CMD python -c "import urllib.request,sys; urllib.request.urlopen('http://127.0.0.1:8000/v1/health', timeout=4)" || exit 1
# API (several processes); workers: `python -m worker --queues cpu` / `--queues train`
CMD ["uvicorn", "--factory", "service.app:create_app", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
