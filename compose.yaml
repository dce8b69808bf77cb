# PACA with docker compose: a zenoh router and the five services, all built from the one Dockerfile.
#
#   GPU (NVIDIA driver and NVIDIA container toolkit on the host):
#     docker compose up --build
#   This reads compose.yaml and, automatically, compose.override.yaml: that file reserves one NVIDIA GPU for
#   generator and attention and sets PACA_DEVICE=cuda. The weights default to Stable Diffusion 1.5
#   (PACA_MODEL=stable-diffusion-v1-5/stable-diffusion-v1-5, or export PACA_MODEL=<hub id> first); they are
#   downloaded once into the `models` volume (HF_HOME=/models), so the first start takes a while.
#
#   CPU (any machine; the project's toy model, 64 px toy-world tables):
#     docker compose -f compose.yaml -f compose.cpu.yaml up --build
#   Naming the files with -f leaves compose.override.yaml out, so no GPU is reserved; compose.cpu.yaml sets
#   PACA_MODEL=/opt/paca/toy (in the image) and PACA_DEVICE=cpu and builds the image with the CPU wheel of torch (paca:cpu).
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
# writes deploy/zenoh/site/ (README, "Robots"); set PACA_ZENOH_SITE=./deploy/zenoh/site in .env. Compose
# refuses to start without it. Where TLS is not wanted, `paca certs init --auth password` makes logins instead
# (tcp/<host>:7447, the same rules keyed on user names); then set PACA_ZENOH_CONNECT=tcp/zenoh:7447 in .env.
# Every service: /healthz, /readyz, /metrics.
# Settings come from PACA_* variables (services/*/settings.py); tests/test_compose.py checks that each one named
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
      - ${PACA_ZENOH_SITE:?run `paca certs init` and set PACA_ZENOH_SITE in .env (README, Robots)}/router:/zenoh/router:ro
      - ${PACA_ZENOH_SITE:?run `paca certs init` and set PACA_ZENOH_SITE in .env (README, Robots)}/router.json5:/zenoh/router.json5:ro
    ports:
      - "7447:7447"

  generator:
    <<: *service
    command: ["paca", "serve", "generator"]
    environment:
      <<: *model-env
    expose:
      - "8001"
    volumes:
      - models:/models
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8001/readyz', timeout=4)"]
      # Downloading and warming up the weights the first time takes minutes.
      start_period: 30m

  attention:
    <<: *service
    command: ["paca", "serve", "attention"]
    environment:
      <<: *model-env
    expose:
      - "8002"
    volumes:
      - models:/models
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8002/readyz', timeout=4)"]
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
      PACA_GENERATOR_URL: http://generator:8001
      PACA_ATTENTION_URL: http://attention:8002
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
      generator:
        condition: service_healthy
      attention:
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
      # ROS 2 robots by configuration (docs/robots.md, ROS 2 robots); recordings go to a mounted folder; the
      # live view needs PACA_FOXGLOVE_HOST=0.0.0.0 and a published port, and then its certificate and key
      # (mounted): its token is the site's PACA_API_KEY unless PACA_FOXGLOVE_TOKEN is set.
      PACA_ROBOTS:
      PACA_ROS2_ROBOTS:
      PACA_ROS2_KEYS:
      PACA_ROS2_DOMAIN:
      PACA_RECORD_DIR:
      PACA_RECORD_MAX_BYTES:
      PACA_FOXGLOVE_PORT:
      PACA_FOXGLOVE_HOST:
      PACA_FOXGLOVE_TOKEN:
      PACA_FOXGLOVE_ORIGINS:
      PACA_FOXGLOVE_CERTIFICATE:
      PACA_FOXGLOVE_PRIVATE_KEY:
    volumes:
      - ${PACA_ZENOH_SITE:?run `paca certs init` and set PACA_ZENOH_SITE in .env (README, Robots)}/bridge:/zenoh/bridge:ro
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
