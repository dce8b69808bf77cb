# The CPU variant: docker compose -f compose.yaml -f compose.cpu.yaml up --build
# Naming the files leaves compose.override.yaml (the GPU reservations) out. The project's toy model on the CPU:
# the whole stack (zenoh, bridge, orchestrator, matcher and the model process) on 64 px toy-world tables; the
# toy weights are in the image, so nothing is downloaded and the model is ready in seconds.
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
    # The toy weights are in the image (19 MB) and load in seconds; no download.
    start_period: 2m

services:
  model:
    <<: *cpu-model
  matcher:
    <<: *cpu-build
  orchestrator:
    <<: *cpu-build
  robot-bridge:
    <<: *cpu-build
