# The GPU part of the stack, read automatically by a plain `docker compose up` (with compose.yaml) and left out
# when files are named with -f (docker compose -f compose.yaml -f compose.cpu.yaml up: the CPU variant).
# Needs the NVIDIA container toolkit on the host. Both services share GPU 0 on a one-GPU machine; on a bigger
# one, replace `count: 1` with `device_ids: ["0"]` and `["1"]` to give each its own.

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
  generator:
    <<: *gpu
  attention:
    <<: *gpu
