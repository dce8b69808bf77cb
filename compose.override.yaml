# The GPU part of the stack, read automatically by a plain `docker compose up` (with compose.yaml) and left out
# when files are named with -f (docker compose -f compose.yaml -f compose.cpu.yaml up: the CPU variant).
# Needs the NVIDIA container toolkit on the host. One GPU for the one model process (generator and attention
# share its weights and its step scheduler); on a machine with several, `device_ids: ["1"]` in place of
# `count: 1` picks another card, and docs/deploy.md says when to go to Ray Serve for more than one.

x-gpu: &gpu
  environment:
    PACA_DEVICE: ${PACA_DEVICE:-cuda}
  deploy:
    resources:
      reservations:
        devices:
          - driver: nvidia
            count: 1
            capabilities: [gpu]

services:
  model:
    <<: *gpu
