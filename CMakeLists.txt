cmake_minimum_required(VERSION 3.25)
project(gcvla_serve VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

# GCVLA_WITH_TORCH=OFF builds everything that does not need libtorch (the
# sanitizer and fuzzing builds of tests/sanitize/run.sh): no gcvla_model,
# gcvla_server, benchmarks, or tests that run them.
option(GCVLA_WITH_TORCH "Build the libtorch model and what needs it" ON)
if(GCVLA_WITH_TORCH)
  find_package(Torch REQUIRED)
endif()
find_package(absl CONFIG REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(Eigen3 REQUIRED)
find_package(nlohmann_json REQUIRED)
# Header-only: Beast/Asio for the openpi websocket front door (server/openpi/).
find_package(Boost 1.74 REQUIRED)
find_package(OpenSSL REQUIRED)
find_package(GTest REQUIRED)
find_package(benchmark REQUIRED)
find_package(Threads REQUIRED)

# All includes are rooted at the repository: #include "models/...".
include_directories(${CMAKE_SOURCE_DIR} ${CMAKE_BINARY_DIR})
add_compile_options(-Wall -Wextra -Wno-unused-parameter)

option(GCVLA_BUILD_TESTS "Build the tests and benchmarks" ON)
# Sanitizers, clang's thread-safety analysis and libFuzzer targets
# (cmake/sanitize.cmake; docs/RELIABILITY.md).
include(cmake/sanitize.cmake)

# In dependency order: proto/ and metrics/ depend on nothing of ours,
# server/ on everything above it.
add_subdirectory(proto)
add_subdirectory(metrics)
add_subdirectory(models)
add_subdirectory(client)
add_subdirectory(scheduler)
add_subdirectory(server)
# The MuJoCo world of gcvla_sim (sim/mujoco), with the main tree: libmujoco
# 2.2.2, EGL and pybind11 (deploy/install-deps.sh installs them); a build
# without them says so and stops, unless GCVLA_WITH_MUJOCO=OFF. Never in the
# sanitizer trees (libmujoco and Mesa are not instrumented). Found by header
# and library: Debian's mujocoConfig.cmake names an include directory that
# only libqhull-dev creates.
option(GCVLA_WITH_MUJOCO "Build the MuJoCo world (sim/mujoco)" ON)
if(GCVLA_WITH_MUJOCO AND GCVLA_WITH_TORCH AND NOT GCVLA_SANITIZE)
  find_path(GCVLA_MUJOCO_INCLUDE_DIR mujoco/mujoco.h)
  find_library(GCVLA_MUJOCO_LIBRARY mujoco)
  if(NOT GCVLA_MUJOCO_INCLUDE_DIR OR NOT GCVLA_MUJOCO_LIBRARY)
    message(FATAL_ERROR "libmujoco not found: run deploy/install-deps.sh "
                        "(libmujoco-dev), or configure with "
                        "-DGCVLA_WITH_MUJOCO=OFF to build without the MuJoCo "
                        "world")
  endif()
  add_subdirectory(sim/mujoco)
endif()
if(GCVLA_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
