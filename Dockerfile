# One image for every PACA service; compose.yaml picks the service with `command: ["paca", "serve", "<name>"]`.
#   docker build -t paca .                        # torch from PyPI: the CUDA build (see below)
#   docker run --rm -p 8000:8000 paca             # the orchestrator (the default CMD)
#   docker run --rm paca paca serve matcher       # any other service
FROM python:3.11-slim

# torch==2.13.0 is pinned in pyproject.toml. On linux/x86_64 the PyPI wheel is the CUDA build: it brings the
# nvidia-* CUDA runtime wheels (several GB) and uses the GPU that the NVIDIA container toolkit hands in
# (compose.override.yaml reserves one); without a GPU the same image runs on the CPU. For a smaller CPU-only
# image build with --build-arg TORCH_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu (pip then prefers
# 2.13.0+cpu); compose.cpu.yaml does that.
ARG TORCH_EXTRA_INDEX_URL=
# Optional extras of pyproject.toml, comma-separated: `--build-arg PACA_EXTRAS=ray` for the image that
# deploy/ray/rayservice.yaml runs (Ray Serve on KubeRay).
ARG PACA_EXTRAS=

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore \
    HF_HOME=/models

# The libraries the open3d wheel links (libOpen3D.so NEEDs libEGL, libGL, libX11, libusb-1.0, libudev, libidn2;
# libgl1 brings libX11) and libgomp for the OpenMP builds; the same list as scripts/system-packages.sh.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libgl1 libgomp1 libusb-1.0-0 libudev1 libidn2-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app

# Dependencies first, in their own layer, so that editing the code does not download torch again.
COPY pyproject.toml README.md ./
RUN PACA_EXTRAS="$PACA_EXTRAS" python -c "import os, tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
extras = [e for e in os.environ['PACA_EXTRAS'].split(',') if e]; \
print('\n'.join(p['dependencies'] + [d for e in extras for d in p['optional-dependencies'][e]]))" \
        > /tmp/requirements.txt \
    && pip install ${TORCH_EXTRA_INDEX_URL:+--extra-index-url "$TORCH_EXTRA_INDEX_URL"} -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

COPY paca/ paca/
COPY services/ services/
COPY proto/ proto/
COPY apps/ apps/
COPY deploy/ deploy/
COPY scripts/ scripts/
RUN pip install --no-deps . && rm -rf build *.egg-info
# The project's trained toy model (tens of MB), a plain diffusers folder: PACA_MODEL=/opt/paca/toy.
COPY models/toy/ /opt/paca/toy/

# Not root. /models is the model cache (HF_HOME): mount a volume there (compose.yaml does for generator and
# attention) so that the weights are downloaded once; a fresh named volume takes this directory's owner.
RUN useradd --create-home --uid 1000 --user-group paca \
    && mkdir -p /models \
    && chown paca:paca /models
USER paca
WORKDIR /home/paca

# orchestrator, generator, attention, matcher, robot-bridge (each service's default PACA_*_PORT)
EXPOSE 8000 8001 8002 8003 8004
CMD ["paca", "serve", "orchestrator"]
