# The CPU variant: docker compose -f compose.yaml -f compose.cpu.yaml up --build
# Naming the files leaves compose.override.yaml (the GPU reservations) out. The project's toy model on the CPU:
# the whole stack (zenoh, bridge, orchestrator, the three services) on 64 px toy-world tables, in seconds.
# The image is built with torch's CPU wheel (no CUDA libraries) and tagged paca:cpu.

x-cpu-build: &cpu-build
  build:
    context: .
    dockerfile: Dockerfile
    args:
      TORCH_EXTRA_INDEX_URL: https://download.pytorch.org/whl/cpu
  image: paca:cpu

x-cpu-model: &cpu-model
  <<: *cpu-build
  environment:
    PACA_MODEL: /opt/paca/toy
    PACA_DEVICE: cpu
  healthcheck:
    # The toy weights are in the image and load in seconds; no download.
    start_period: 2m

services:
  generator:
    <<: *cpu-model
  attention:
    <<: *cpu-model
  matcher:
    <<: *cpu-build
  orchestrator:
    <<: *cpu-build
  robot-bridge:
    <<: *cpu-build
