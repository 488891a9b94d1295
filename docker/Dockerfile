# train-advisory on Debian bookworm (Python 3.11), set up exactly as the README's first command.
# Not built in development (no Docker engine there); kept correct by construction: it runs
# scripts/setup.sh, the same idempotent set-up a user runs by hand.
#
#   docker build -f docker/Dockerfile -t train-advisory .
#   docker run --rm train-advisory                      # the main job: train-advisory demo
#   docker run --rm train-advisory bash scripts/test.sh # the test suite (installs chromium as root)
#   docker compose -f docker/compose.yaml up --build    # the stack with the display on 127.0.0.1:9090
FROM debian:bookworm-slim

RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      python3 python3-venv python3-dev cmake g++ make npm ca-certificates \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/train-advisory
COPY . .
RUN bash scripts/setup.sh
# (its last step compiles the engine into numba's cache beside the sources, in the image: a
# replanner started from it loads machine code instead of compiling first)
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    PATH=/opt/train-advisory/.venv/bin:$PATH
CMD ["train-advisory", "demo"]
