#!/usr/bin/env bash
# Makes (once) the Python virtual environment `make bench-torch` runs scripts/bench-torch.py in:
# PyTorch on the CPU, the reference column of `rtexpo bench nets`. Prints the path of its python.
# The environment lives in target/torchenv (about 4 GiB, most of it CUDA libraries).
#
# PyPI's Linux torch wheel is the CUDA build: libtorch_cuda.so is linked into libtorch.so and
# needs cuBLAS, cuDNN, NCCL, ... to be present for `import torch` to load, even on a machine
# without a GPU. So torch is installed without its dependency resolution and with exactly the
# libraries the shared objects load (checked with readelf -d: no triton, cuda-bindings, cuSOLVER,
# nvtx or CUDA headers, which only compile / GPU linear algebra / profiling use), plus the pure
# Python packages torch imports (sympy is needed by the optimizers, through torch._dynamo).
set -euo pipefail
cd "$(dirname "$0")/.."
ENV=target/torchenv
TORCH=2.15.0
mkdir -p target
exec 9> target/torchenv.lock
flock 9
if [ ! -x "$ENV/bin/python" ] ||
  ! "$ENV/bin/python" -W ignore -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '$TORCH')" 2>/dev/null; then
  rm -rf "$ENV"
  python3 -m venv "$ENV" >&2
  # Every package pinned and --no-deps: the whole closure is listed here.
  "$ENV/bin/pip" install --quiet --disable-pip-version-check --no-deps \
    "torch==$TORCH" \
    "nvidia-cuda-runtime==13.2.86" "nvidia-cuda-cupti==13.2.86" "nvidia-cuda-nvrtc==13.2.86" \
    "nvidia-cublas==13.4.1.3" "nvidia-cufft==12.2.0.57" "nvidia-cufile==1.17.1.22" \
    "nvidia-cusparse==12.7.10.12" "nvidia-nvjitlink==13.5.79" \
    "nvidia-cudnn-cu13==9.26.0.51" "nvidia-cusparselt-cu13==0.8.1" \
    "nvidia-nccl-cu13==2.30.7" "nvidia-nvshmem-cu13==3.7.2" \
    "filelock==4.2.11" "typing-extensions==4.16.0" "setuptools==84.2.1" \
    "sympy==1.14.0" "mpmath==1.3.0" "networkx==3.6.1" "jinja2==3.1.6" "markupsafe==3.0.4" \
    "fsspec==2026.9.0" >&2
  "$ENV/bin/python" -W ignore -c "import torch; torch.optim.Adam([torch.zeros(1, requires_grad=True)])" >&2
fi
echo "$PWD/$ENV/bin/python"
