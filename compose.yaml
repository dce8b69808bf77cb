# PACA with docker compose: a zenoh router, the robot bridge, the orchestrator, the matcher and one `model`
# process (generator and attention on one model and one step scheduler), all built from the one Dockerfile.
# A step by step guide: docs/deploy.md. Every setting: docs/settings.md.
#
#   GPU (NVIDIA driver and NVIDIA container toolkit on the host):
#     docker compose up --build
#   This reads compose.yaml and, automatically, compose.override.yaml: that file reserves one NVIDIA GPU for the
#   model service and sets PACA_DEVICE=cuda. The default model of this variant is Stable Diffusion 1.5
#   (PACA_MODEL=stable-diffusion-v1-5/stable-diffusion-v1-5, with the line ControlNet
#   lllyasviel/control_v11p_sd15_mlsd and Marigold prs-eth/marigold-depth-v1-1; export PACA_MODEL=<hub id or
#   folder> first for others). The first start downloads them once into the `models` volume (HF_HOME=/models;
#   about 11 GB of fp32 files) and warms them up: allow up to 30 minutes (the healthcheck's start_period).
#
#   CPU (any machine; the project's toy model, 64 px toy-world tables):
#     docker compose -f compose.yaml -f compose.cpu.yaml up --build
#   Naming the files with -f leaves compose.override.yaml out, so no GPU is reserved; compose.cpu.yaml sets
#   PACA_MODEL=/opt/paca/toy (in the image: no download) and PACA_DEVICE=cpu and builds the image with the CPU
#   wheel of torch (paca:cpu). The model is ready within a minute or two of the container's start.
#
# The GPU reservations live in compose.override.yaml rather than here because a compose override can only add
# to a `deploy` section: removing it needs the `!reset` tag, which only Docker Compose v2.24+ reads, and the
# Debian docker-compose (1.29) that tests/test_compose.py validates these files with rejects it.
#
# The API: http://localhost:8000 (orchestrator, POST /v1/rearrange, `Authorization: Bearer $PACA_API_KEY`).
# Every service needs the site's key: put PACA_API_KEY in .env (cp .env.example .env); compose refuses to start
# without one.
# Robots: zenoh on tls/<host>:7447 (keys paca/robots/{id}/...), mutual TLS only, each robot allowed its own keys.
# The site's certificates and the router's rules come first: `paca certs init --host <this host> --robot r1`
# writes deploy/zenoh/site/ (docs/deploy.md); set PACA_ZENOH_SITE=./deploy/zenoh/site in .env. Compose
# refuses to start without it. Where TLS is not wanted, `paca certs init --auth password` makes logins instead
# (tcp/<host>:7447, the same rules keyed on user names); then set PACA_ZENOH_CONNECT=tcp/zenoh:7447 in .env.
# Every service: /healthz, /readyz, /metrics.
# Settings come from PACA_* variables (docs/settings.md); tests/test_compose.py checks that each one named
# here is a field of that service's settings class. A variable listed without a value is passed through from
# the shell that runs compose when set there (export PACA_QUEUE_SIZE=8), and left to the settings default if not.

x-service: &service
  build:
    context: .
    dockerfile: Dockerfile
  image: paca:latest
  init: true
  restart: unless-stopped

x-healthcheck: &healthcheck
  interval: 10s
  timeout: 5s
  retries: 3
  start_period: 60s

x-env: &env
  PACA_HOST: 0.0.0.0
  PACA_LOG_LEVEL: ${PACA_LOG_LEVEL:-info}
  # Every service's routes but /healthz and /readyz require `Authorization: Bearer <key>`; the orchestrator passes
  # it on, the bridge sends it. No default: a stack reachable from the network is not left open.
  PACA_API_KEY: ${PACA_API_KEY:?set PACA_API_KEY in .env (cp .env.example .env), e.g. openssl rand -hex 32}

x-model-env: &model-env
  <<: *env
  PACA_MODEL: ${PACA_MODEL:-stable-diffusion-v1-5/stable-diffusion-v1-5}
  PACA_DEVICE: ${PACA_DEVICE:-auto}
  # Passed through when set on the host, else the settings default (a key with no value is left unset):
  # ControlNet and Marigold depth weights (default: the ones that go with PACA_MODEL), dtype, queue, batching
  # (rows per UNet call; 1 = one request at a time), torch.compile of the UNet, warm-up.
  PACA_CONTROLNET_MODEL:
  PACA_DEPTH_MODEL:
  PACA_DTYPE:
  PACA_WEIGHTS_SEED:
  PACA_QUEUE_SIZE:
  PACA_MAX_BATCH:
  PACA_COMPILE:
  PACA_MAX_SIDE:
  PACA_WARMUP:

services:
  zenoh:
    # The router; the same 1.x release as the eclipse-zenoh Python package in pyproject.toml.
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    # TLS listener, mutual TLS and access control: deploy/zenoh/site/router.json5, written by `paca certs`.
    command: ["-c", "/zenoh/router.json5"]
    # Only the router's own certificate and its rules: the CA's key stays on the host that enrols robots.
    volumes:
      - ${PACA_ZENOH_SITE:?run `paca certs init` and set PACA_ZENOH_SITE in .env (docs/deploy.md)}/router:/zenoh/router:ro
      - ${PACA_ZENOH_SITE:?run `paca certs init` and set PACA_ZENOH_SITE in .env (docs/deploy.md)}/router.json5:/zenoh/router.json5:ro
    ports:
      - "7447:7447"

  model:
    <<: *service
    # Generator and attention in one process: one copy of the weights in memory and one step scheduler, so a
    # plan's goal generation and inversion (and every robot's work) share UNet calls. :8001 is the generator
    # (POST /v1/generate), :8002 the attention service (POST /v1/invert).
    command: ["paca", "serve", "generator", "attention"]
    environment:
      <<: *model-env
    expose:
      - "8001"
      - "8002"
    volumes:
      - models:/models
    healthcheck:
      <<: *healthcheck
      # Healthy when both halves are ready (their /readyz answer 503 until the model is loaded and warm).
      test: ["CMD", "python", "-c", "import urllib.request as u; [u.urlopen(f'http://127.0.0.1:{p}/readyz', timeout=4) for p in (8001, 8002)]"]
      # The first start downloads the weights into the `models` volume (SD 1.5, its line ControlNet and
      # Marigold: about 11 GB) and warms them up: up to 30 minutes. Later starts read the volume: a minute or two.
      start_period: 30m

  matcher:
    <<: *service
    command: ["paca", "serve", "matcher"]
    environment:
      <<: *env
      PACA_MAX_CONCURRENCY:
      PACA_MAX_INSTANCES_PER_WORD:
    expose:
      - "8003"
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8003/readyz', timeout=4)"]

  orchestrator:
    <<: *service
    command: ["paca", "serve", "orchestrator"]
    environment:
      <<: *env
      PACA_GENERATOR_URL: http://model:8001
      PACA_ATTENTION_URL: http://model:8002
      PACA_MATCHER_URL: http://matcher:8003
      PACA_INFERENCE_TIMEOUT_S:
      PACA_PLAN_TIMEOUT_S:
      PACA_RETRIES:
    ports:
      - "${PACA_ORCHESTRATOR_PUBLISH:-8000}:8000"
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/readyz', timeout=4)"]
    depends_on:
      model:
        condition: service_healthy
      matcher:
        condition: service_healthy

  robot-bridge:
    <<: *service
    command: ["paca", "serve", "robot-bridge"]
    environment:
      <<: *env
      PACA_ORCHESTRATOR_URL: http://orchestrator:8000
      PACA_ORCHESTRATOR_API_KEY: ${PACA_API_KEY:?set PACA_API_KEY in .env (cp .env.example .env)}
      PACA_ZENOH_MODE: client
      # comma-separated endpoints; a password site (`paca certs init --auth password`) sets tcp/zenoh:7447 in .env
      PACA_ZENOH_CONNECT: ${PACA_ZENOH_CONNECT:-tls/zenoh:7447}
      PACA_ZENOH_IDENTITY: /zenoh/bridge  # the bridge's certificate or login (name paca-bridge) from the site
      PACA_MAX_INFLIGHT:
      PACA_MAX_ITERATIONS:
      PACA_GOAL_ATTEMPTS:
      PACA_SETTLE_S:
      # ROS 2 robots by configuration (docs/ros2.md); recordings go to a mounted folder; the
      # live view needs PACA_FOXGLOVE_HOST=0.0.0.0 and a published port, and then its certificate and key
      # (mounted): its token is the site's PACA_API_KEY unless PACA_FOXGLOVE_TOKEN is set.
      PACA_ROBOTS:
      PACA_ROS2_ROBOTS:
      PACA_ROS2_KEYS:
      PACA_ROS2_DOMAIN:
      PACA_ROS2_DISTRO:
      PACA_ROS2_SYNC_S:
      PACA_ROS2_RATE_HZ:
      PACA_ROS2_COLOR_TOPIC:
      PACA_ROS2_DEPTH_TOPIC:
      PACA_ROS2_INFO_TOPIC:
      PACA_RECORD_DIR:
      PACA_RECORD_MAX_BYTES:
      PACA_FOXGLOVE_PORT:
      PACA_FOXGLOVE_HOST:
      PACA_FOXGLOVE_TOKEN:
      PACA_FOXGLOVE_ORIGINS:
      PACA_FOXGLOVE_CERTIFICATE:
      PACA_FOXGLOVE_PRIVATE_KEY:
    volumes:
      - ${PACA_ZENOH_SITE:?run `paca certs init` and set PACA_ZENOH_SITE in .env (docs/deploy.md)}/bridge:/zenoh/bridge:ro
    expose:
      - "8004"
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8004/readyz', timeout=4)"]
    depends_on:
      orchestrator:
        condition: service_healthy
      # No healthcheck for the router: the eclipse/zenoh image is alpine plus zenohd, with no probe known to work
      # in every release. It is up in milliseconds, long before the orchestrator is healthy, and the bridge
      # reconnects anyway (PACA_ZENOH_RETRY_MS).
      zenoh:
        condition: service_started

volumes:
  models:
