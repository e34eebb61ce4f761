# syntax=docker/dockerfile:1
# The onboard flight process, for the vehicle's computer (an arm64 Jetson) and for simulated vehicles.
# Multi-arch: the base is an official multi-arch image and every dependency installs from a prebuilt wheel
# (--only-binary: no compiler, no architecture-specific download), so the same file builds for both:
#   docker buildx build --platform linux/arm64,linux/amd64 -f docker/flight.Dockerfile -t xwing-flight .
# On the vehicle, against the FC's UART (docs/deployment.md):
#   docker run --rm --network host --device /dev/ttyTHS1 -v /etc/xwing:/etc/xwing:ro xwing-flight \
#     flight --vehicle x1 --fc serial:/dev/ttyTHS1:921600 --signing-key-file /etc/xwing/mavlink.key \
#     --zenoh-mode client --zenoh-connect tcp/GROUND_HOST:7447 --zenoh-config /etc/xwing/zenoh/usrpwd.json5
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    XWING_HOME=/home/xwing/.xwing

# A fixed uid/gid (mounted secrets are chowned to it); dialout owns the FC's serial device.
RUN groupadd --gid 10001 xwing \
 && useradd --uid 10001 --gid xwing --groups dialout --create-home --home-dir /home/xwing \
            --shell /usr/sbin/nologin xwing \
 && install -d -o xwing -g xwing /home/xwing/.xwing /home/xwing/.xwing/onboard

WORKDIR /tmp/xwing-src
COPY pyproject.toml README.md ./
COPY flight flight
COPY sim sim
COPY gcs gcs
COPY xwing xwing
WORKDIR /
RUN pip install --only-binary=:all: '/tmp/xwing-src[flight]' \
 && rm -rf /tmp/xwing-src \
 && xwing flight --help >/dev/null

USER 10001:10001
WORKDIR /home/xwing
EXPOSE 7447/tcp
ENTRYPOINT ["xwing"]
CMD ["flight", "--vehicle", "x1", "--fc", "serial:/dev/ttyTHS1:921600", "--zenoh-listen", "tcp/0.0.0.0:7447"]
