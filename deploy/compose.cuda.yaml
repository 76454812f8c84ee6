# GPU override for compose.yaml (NVIDIA Container Toolkit on the host, driver >= 580 for CUDA 13):
#
#   docker compose -f deploy/compose.yaml -f deploy/compose.cuda.yaml up --build -d
#
# PANODEPTH_DEVICE=cuda makes a host without a usable GPU fail at start instead of serving on CPU.
services:
  panodepth:
    build:
      dockerfile: deploy/Dockerfile.cuda
    image: panodepth:cuda
    environment:
      PANODEPTH_DEVICE: cuda
      PANODEPTH_SESSIONS: "2"
      PANODEPTH_SGM_THREADS: "4"
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
