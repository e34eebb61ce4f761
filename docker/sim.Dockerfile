# syntax=docker/dockerfile:1
# The real-time simulator: the plant plus the flight controller's MAVLink contract on UDP, mocap on Zenoh.
# It stands in for the airframe: an `xwing flight` pointed at udp:THIS_HOST:14550 flies it.
#   docker build -f docker/sim.Dockerfile -t xwing-sim .
#   docker run --rm -p 14550:14550/udp -p 7447:7447 xwing-sim      # then, elsewhere:
#   xwing flight --fc udp:SIM_HOST:14550 --zenoh-connect tcp/SIM_HOST:7447 ...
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
WORKDIR /
# The trim run compiles the wings' numba kernel into NUMBA_CACHE_DIR, handed to the image's user (numba wants a
# cache folder it can write), so a container's first simulated step does not wait a second for the compiler.
RUN pip install --only-binary=:all: '/tmp/xwing-src[sim]' \
 && rm -rf /tmp/xwing-src \
 && xwing sim --help >/dev/null \
 && xwing trim --airframe xwing-naca0015 --speed 12 >/dev/null \
 && chown -R xwing:xwing /home/xwing/.cache

USER 10001:10001
WORKDIR /home/xwing
EXPOSE 14550/udp 7447/tcp
ENTRYPOINT ["xwing"]
CMD ["sim", "--vehicle", "x1", "--fc", "udp:0.0.0.0:14550", "--zenoh-listen", "tcp/0.0.0.0:7447"]
