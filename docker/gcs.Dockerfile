# syntax=docker/dockerfile:1
# The ground server: REST + WebSocket API, the browser console, the 3D view, logs.
#   docker build -f docker/gcs.Dockerfile -t xwing-gcs .
#   docker run --rm -p 127.0.0.1:8000:8000 -v xwing-gcs:/home/xwing/.xwing xwing-gcs \
#     gcs --host 0.0.0.0 --no-browser --zenoh-mode client --zenoh-connect tcp/ROUTER:7447
# The console URL with the operator token is printed at start (`docker logs`); XWING_TOKEN and
# XWING_VIEWER_TOKEN set the tokens instead, else they are kept in the volume (tokens.json, 0600).
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    XWING_HOME=/home/xwing/.xwing NUMBA_CACHE_DIR=/home/xwing/.cache/numba

RUN groupadd --gid 10001 xwing \
 && useradd --uid 10001 --gid xwing --create-home --home-dir /home/xwing --shell /usr/sbin/nologin xwing \
 && install -d -o xwing -g xwing /home/xwing/.xwing

WORKDIR /tmp/xwing-src
COPY pyproject.toml README.md ./
COPY flight flight
COPY sim sim
COPY gcs gcs
COPY xwing xwing
COPY web web
# The wheel carries the console under share/xwing/web (pyproject data-files), where gcs/server.py looks.
WORKDIR /
# The trim run compiles the wings' numba kernel into NUMBA_CACHE_DIR, handed to the image's user (numba wants a
# cache folder it can write), so a container's first simulated step does not wait a second for the compiler.
RUN pip install --only-binary=:all: '/tmp/xwing-src[gcs]' \
 && rm -rf /tmp/xwing-src \
 && test -f /usr/local/share/xwing/web/index.html \
 && xwing gcs --help >/dev/null \
 && xwing trim --airframe xwing-naca0015 --speed 12 >/dev/null \
 && chown -R xwing:xwing /home/xwing/.cache

USER 10001:10001
WORKDIR /home/xwing
EXPOSE 8000/tcp 8001/tcp
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s \
  CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=2)"]
ENTRYPOINT ["xwing"]
CMD ["gcs", "--host", "0.0.0.0", "--port", "8000", "--no-browser"]
