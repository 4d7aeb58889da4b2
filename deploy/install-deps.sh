#!/usr/bin/env bash
# Installs every Debian package that gcvla-serve's build, tests and benchmarks
# need. Idempotent: packages already present are left alone.
set -euo pipefail

packages=(
  build-essential cmake ninja-build pkg-config git
  libtorch-dev libopenblas0-pthread
  # oneDNN headers for the fp32 matmul path (models/nn/onednn_matmul.h).
  libdnnl-dev
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libopencv-dev libeigen3-dev libabsl-dev libssl-dev
  openssl
  libgtest-dev libgmock-dev libbenchmark-dev
  nlohmann-json3-dev libmicrohttpd-dev
  # The openpi websocket front door (server/openpi/): Boost.Beast and
  # msgpack, both header-only; its Python tests' client.
  libboost-dev libmsgpack-cxx-dev python3-websockets python3-msgpack
  prometheus
  nginx-light
  systemd
  clang-14 libclang-rt-14-dev llvm-14
  python3-grpcio python3-protobuf python3-numpy python3-torch python3-pytest
  python3-yaml
  python3-venv python3-pip python3-setuptools python3-wheel
  python3-matplotlib
  python3-pil
  curl
  stress-ng
  # The MuJoCo world of gcvla_sim (sim/mujoco): libmujoco 2.2.2, EGL with
  # Mesa's software rasterizer for headless rendering, pybind11 for the
  # Python module.
  libmujoco-dev libegl-dev libegl-mesa0 libgl1-mesa-dri
  python3-pybind11 pybind11-dev python3-dev
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#packages[@]} packages present"
  exit 0
fi

echo "install-deps: installing ${missing[*]}"
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
